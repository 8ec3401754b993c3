"""`swarm replay SOURCE --scenario SCENARIO --out DIR`: run sensing and law on recorded poses."""

from __future__ import annotations

from pathlib import Path

from swarm.config import load_scenario
from swarm.errors import UserError

NAME = "replay"
ORDER = 40
HELP = ("run the ground station's sensing and law on a Motive CSV export or a run directory of `swarm run` "
        "and write what it would have sent")


def add_arguments(p):
    p.add_argument("source", help="a Motive CSV export, or a run directory written by `swarm run`")
    p.add_argument("--scenario", help="scenario with formation, control and mocap.bodies (a run directory's own "
                                      "config.yaml by default)")
    p.add_argument("--out", required=True, help="output directory")


def run(args) -> int:
    from swarm.mocap.motive_csv import MotiveCsvSource
    from swarm.replay import replay, write_replay
    from swarm.run_replay import is_run_dir

    src = Path(args.source)
    if is_run_dir(src) and args.scenario is None:
        return _replay_run_dir(src, Path(args.out))
    if args.scenario is None:
        raise UserError(f"{src}: --scenario is needed for a Motive export")
    s = load_scenario(args.scenario)
    mocap = s.sections.get("mocap")
    if mocap is None:
        raise UserError(f"{args.scenario}: replay needs a mocap section with bodies: {{agent id: rigid body name}}")
    kind = "recording" if src.is_dir() else (mocap.type if mocap.type in ("motive_csv", "recording") else "motive_csv")
    if kind == "recording":
        from swarm.run_replay import RecordingSource

        if not is_run_dir(src):
            raise UserError(f"{src}: not a run directory of `swarm run` (no mocap.csv / config.yaml)")
        source = RecordingSource(src, mocap.bodies)
    else:
        source = MotiveCsvSource(src, mocap.bodies, up_axis=mocap.up_axis, units=mocap.units,
                                 euler_order=mocap.euler_order)
    res = replay(s, source, mocap.bodies, max_speed=mocap.max_speed)
    summary = write_replay(Path(args.out), s, res, str(src))
    print(
        f"{s.name}: replayed {summary['frames']} frames of {src.name} ({summary['frames_all_tracked']} with every "
        f"body tracked, lost {summary['lost_frames']}); wrote {args.out}/timeseries.csv and summary.json"
    )
    return 0


def _replay_run_dir(src: Path, out: Path) -> int:
    """Re-run the law on what it consumed in flight; compare with the logged commands."""
    import csv
    import json

    from swarm.run_replay import replay_run

    r = replay_run(src)
    f = r.scenario.formation
    fol = [f.ids[i] for i in f.followers]
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "setpoints.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t"] + [f"u_{a}_{c}" for a in fol for c in "xyz"] + [f"logged_u_{a}_{c}" for a in fol for c in "xyz"]
                   + [f"what_{a}_{c}" for a in fol for c in "xyz"])
        for k in range(len(r.t)):
            w.writerow([repr(float(r.t[k]))] + [repr(float(x)) for x in r.u[k].reshape(-1)]
                       + [repr(float(x)) for x in r.u_logged[k].reshape(-1)] + [repr(float(x)) for x in r.w_hat[k].reshape(-1)])
    summary = {"source": str(src), "frames": int(len(r.t)), "identical": r.identical, "max_abs_diff": r.max_abs_diff}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    verdict = "identical to the logged setpoints" if r.identical else f"differ by up to {r.max_abs_diff:.3g} m/s"
    print(f"{r.scenario.name}: replayed {len(r.t)} law steps of {src}: commands {verdict}; wrote {out}/setpoints.csv")
    return 0 if r.identical else 1
