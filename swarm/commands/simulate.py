"""`swarm simulate SCENARIO --out DIR`: the paper's kinematic model (eqs. 17 and 29)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from swarm.config import Ctx, load_scenario, parse_control, parse_simulation
from swarm.errors import UserError

NAME = "simulate"
ORDER = 20
HELP = "run the kinematic simulation of a scenario and write timeseries.csv and summary.json"


def add_arguments(p):
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--duration", type=float, help="override simulation.duration (s)")
    p.add_argument("--seed", type=int, help="override simulation.seed (random local frames)")
    p.add_argument("--kp", type=float, help="override control.kp")
    p.add_argument("--ke", type=float, help="override control.ke (0: the baseline without estimate)")
    p.add_argument("--alpha", type=float, help="override control.alpha (1: the linear baseline)")


def run(args) -> int:
    from swarm.kinematic import simulate
    from swarm.output import write_outputs

    s = load_scenario(args.scenario, require_simulation=True)
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration must be > 0, got {args.duration}")
    if args.seed is not None:
        if args.seed < 0:
            raise UserError(f"--seed must be >= 0, got {args.seed}")
        raw = dict(s.raw["simulation"])
        raw["seed"] = args.seed
        s.simulation = parse_simulation(Ctx(s.path), raw, s.formation)
    overrides = {k: getattr(args, k) for k in ("kp", "ke", "alpha") if getattr(args, k) is not None}
    if overrides:
        raw = dict(s.raw["control"])
        raw.update(overrides)
        s.control = parse_control(Ctx("command line"), raw)
    res = simulate(s, duration=args.duration)
    out = Path(args.out)
    summary = write_outputs(out, s, res)
    st = summary["settling_time_s"]
    print(
        f"{s.name}: error norm {summary['error_norm_initial']:.4g} -> {summary['error_norm_final']:.4g}, "
        f"settling time {'never' if st is None else f'{st:.2f} s'}, {res.steps} steps in {res.wall_time_s:.2f} s; "
        f"wrote {out}/timeseries.csv and summary.json"
    )
    return 0
