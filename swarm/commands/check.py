"""`swarm check SCENARIO`: validate a scenario and report its rigidity (Lemmas 1 and 3)."""

from __future__ import annotations

from swarm.config import load_scenario
from swarm.formation import rigidity_report

NAME = "check"
ORDER = 10
HELP = "validate a scenario file and print its rigidity report"


def add_arguments(p):
    p.add_argument("scenario", help="scenario YAML file")


def run(args) -> int:
    s = load_scenario(args.scenario)
    f = s.formation
    rep = rigidity_report(f)
    print(f"{s.name}: ok")
    print(f"  agents n = {rep.n} ({len(f.leaders)} leaders, {len(f.followers)} followers), edges m = {rep.m}, d = {rep.d}")
    print(f"  rank R_E = {rep.rank} (Lemma 1 needs {rep.rank_required}): infinitesimally elevation-angle rigid")
    print(f"  lambda_min^+(R_E M_bar R_E^T) = {rep.lambda_min_plus:.6g}")
    if rep.redundant_edges > 0:
        print(
            f"  note: {rep.redundant_edges} redundant follower edge(s): Lemma 3's bound, and so eq. (24), "
            "holds only near the desired formation, not globally"
        )
    kind = "rod height h_c" if f.dimension == 2 else "ball radius r_c"
    print(f"  rho ({kind}) = {f.rho:g} m")
    print(f"  desired elevation angles: min {rep.theta_min_deg:.3f} deg, max {rep.theta_max_deg:.3f} deg")
    return 0
