"""`swarm run DEPLOYMENT [--out DIR] [--dry-run]`: fly the formation (docs/daemon.md).

Ctrl-C lands all vehicles now; a second Ctrl-C stops every motor (emergency stop)."""

from __future__ import annotations

import time
from pathlib import Path

from swarm.errors import UserError

NAME = "run"
ORDER = 60
HELP = "fly the FTISS formation on the deployment's MAVLink vehicles from live mocap"


def add_arguments(p):
    p.add_argument("deployment", help="deployment YAML (scenario + vehicles + mocap [+ flight, limits, signing])")
    p.add_argument("--out", help="run directory (default runs/<name>-<time>)")
    p.add_argument("--dry-run", action="store_true",
                   help="live mocap and links, nothing armed or sent; the commands are computed and recorded")
    p.add_argument("--duration", type=float, help="override flight.duration (s of formation phase)")
    p.add_argument("--quiet", action="store_true", help="no live status display")


def run(args) -> int:
    from swarm.config.scenario import load_scenario
    from swarm.flight.daemon import FlightDaemon

    s = load_scenario(args.deployment)
    if "vehicles" not in s.sections or "mocap" not in s.sections:
        raise UserError(f"{args.deployment}: a deployment needs vehicles and mocap sections (see docs/config.md)")
    if s.sections["mocap"].type in (None, "motive_csv", "recording"):
        raise UserError(f"{args.deployment}: mocap.type must be a live source "
                        "(optitrack, natnet, vicon, qualisys, vrpn, mock)")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration must be > 0, got {args.duration}")
    key = s.sections["signing"].key() if "signing" in s.sections else None
    out = Path(args.out) if args.out else Path("runs") / f"{s.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    d = FlightDaemon(s, out, dry_run=args.dry_run, signing_key=key, status=not args.quiet, duration=args.duration)
    summary = d.run()
    print(f"run directory: {out}")
    print(f"status: {summary['status']}")
    if summary.get("error_norm_final") is not None and summary.get("latency_ms"):
        print(f"formation error norm: {summary['error_norm_initial']:.4f} -> {summary['error_norm_final']:.4f} "
              f"(settled mean {summary['error_norm_settled_mean']:.4f}); "
              f"latency p50 {summary['latency_ms']['p50']:.3f} ms, "
              f"p99 {summary['latency_ms']['p99']:.3f} ms")
    return 0 if summary["status"] == "ok" else 1
