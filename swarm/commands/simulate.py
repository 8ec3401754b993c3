"""`swarm simulate SCENARIO --out DIR`: the kinematic model (eqs. 17 and 29) or the quadrotor model.

``simulation.model`` picks it: ``kinematic`` (swarm/kinematic.py) or ``quadrotor`` (swarm/quadrotor.py:
the SITL's Crazyflie dynamics and onboard control, stepped in-process). A run that ends in a geometry
fault or a crash is reported in one line (exit 1).
"""

from __future__ import annotations

from pathlib import Path

from swarm.config.scenario import MODELS, Ctx, load_scenario, parse_control, parse_simulation
from swarm.errors import UserError

NAME = "simulate"
ORDER = 20
HELP = "simulate a scenario (kinematic or quadrotor model) and write timeseries.csv and summary.json"


def add_arguments(p):
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--duration", type=float, help="override simulation.duration (s)")
    p.add_argument("--seed", type=int, help="override simulation.seed (random local frames)")
    p.add_argument("--model", choices=MODELS, help="override simulation.model")
    p.add_argument("--kp", type=float, help="override control.kp")
    p.add_argument("--ke", type=float, help="override control.ke (0: the baseline without estimate)")
    p.add_argument("--alpha", type=float, help="override control.alpha (1: the linear baseline)")


def run(args) -> int:
    from swarm.errors import GeometryFault
    from swarm.sim.kinematic import simulate
    from swarm.report.output import write_outputs
    from swarm.sim.quadrotor import FlightFault, simulate_quadrotor

    s = load_scenario(args.scenario, require_simulation=True)
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration must be > 0, got {args.duration}")
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed must be >= 0, got {args.seed}")
    if args.seed is not None or args.model is not None:
        raw = dict(s.raw["simulation"])
        if args.seed is not None:
            raw["seed"] = args.seed
        if args.model is not None:
            raw["model"] = args.model
        s.simulation = parse_simulation(Ctx(s.path), raw, s.formation)
    overrides = {k: getattr(args, k) for k in ("kp", "ke", "alpha") if getattr(args, k) is not None}
    if overrides:
        raw = dict(s.raw["control"])
        raw.update(overrides)
        s.control = parse_control(Ctx("command line"), raw)
    model = s.simulation.model
    try:
        res = (simulate_quadrotor if model == "quadrotor" else simulate)(s, duration=args.duration)
    except (GeometryFault, FlightFault) as exc:
        kind = "crash" if isinstance(exc, FlightFault) else "geometry fault"
        raise UserError(f"{s.name} ({model} model): {kind}: {exc}") from None
    out = Path(args.out)
    summary = write_outputs(out, s, res)
    st = summary["settling_time_s"]
    print(
        f"{s.name}: error norm {summary['error_norm_initial']:.4g} -> {summary['error_norm_final']:.4g}, "
        f"settling time {'never' if st is None else f'{st:.2f} s'}, {res.steps} "
        f"{'physics ' if model == 'quadrotor' else ''}steps in {res.wall_time_s:.2f} s ({model} model); "
        f"wrote {out}/timeseries.csv and summary.json"
    )
    return 0
