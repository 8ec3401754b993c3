"""`swarm estop CONFIG`: emergency motor stop of every vehicle of a config, from any terminal,
independent of a running daemon: the fleet's motor stop (MAVLink: force-disarm with 21196 and flight
termination), repeated until each vehicle reports disarmed (or --timeout passes). The same stop as
the daemon's second Ctrl-C (swarm.flight.landing.stop_motors)."""

from __future__ import annotations

NAME = "estop"
ORDER = 70
HELP = "emergency stop: cut the motors of every vehicle of a config now"


def add_arguments(p):
    p.add_argument("config", help="a deployment or SITL config (its vehicles section)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for every vehicle to confirm")


def run(args) -> int:
    from swarm.config.load import load_vehicles
    from swarm.flight.landing import stop_motors
    from swarm.vehicles import make_fleet

    vehicles, key, gcs = load_vehicles(args.config)
    fleet = make_fleet(list(vehicles), vehicles, gcs_sysid=gcs, gcs_compid=191, signing_key=key)
    fleet.open(None, None, None)
    try:
        todo = set(stop_motors(fleet, range(fleet.n), args.timeout))
        for k, a in enumerate(fleet.names):
            state = "NOT CONFIRMED (no disarmed heartbeat)" if k in todo else "stopped (reports disarmed)"
            print(f"vehicle {a} ({fleet.endpoint(k)}): {state}")
    finally:
        fleet.close()
    return 0 if not todo else 1
