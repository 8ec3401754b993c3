"""`swarm replay SOURCE --scenario SCENARIO --out DIR`: run sensing and law on recorded poses."""

from __future__ import annotations

from pathlib import Path

from swarm.config import load_scenario
from swarm.errors import UserError

NAME = "replay"
ORDER = 40
HELP = "run the ground station's sensing and law on a Motive CSV export and write what it would have sent"


def add_arguments(p):
    p.add_argument("source", help="a Motive CSV export")
    p.add_argument("--scenario", required=True, help="scenario with formation, control and mocap.bodies")
    p.add_argument("--out", required=True, help="output directory")


def run(args) -> int:
    from swarm.mocap.motive_csv import MotiveCsvSource
    from swarm.replay import replay, write_replay

    s = load_scenario(args.scenario)
    mocap = s.sections.get("mocap")
    if mocap is None:
        raise UserError(f"{args.scenario}: replay needs a mocap section with bodies: {{agent id: rigid body name}}")
    src = Path(args.source)
    kind = mocap.type or ("recording" if src.is_dir() else "motive_csv")
    if kind != "motive_csv":
        raise UserError(f"{src}: replaying a {kind} source is not supported yet (Motive CSV exports are)")
    source = MotiveCsvSource(src, mocap.bodies, up_axis=mocap.up_axis, units=mocap.units, euler_order=mocap.euler_order)
    res = replay(s, source, mocap.bodies, max_speed=mocap.max_speed)
    summary = write_replay(Path(args.out), s, res, str(src))
    print(
        f"{s.name}: replayed {summary['frames']} frames of {src.name} ({summary['frames_all_tracked']} with every "
        f"body tracked, lost {summary['lost_frames']}); wrote {args.out}/timeseries.csv and summary.json"
    )
    return 0
