"""`swarm estop CONFIG`: emergency motor stop of every vehicle of a config, from any terminal,
independent of a running daemon: force-disarm (COMPONENT_ARM_DISARM with 21196) and flight
termination, repeated until each vehicle reports disarmed (or 3 s pass)."""

from __future__ import annotations

import time

NAME = "estop"
ORDER = 70
HELP = "emergency stop: cut the motors of every vehicle of a config now"


def add_arguments(p):
    p.add_argument("config", help="a deployment or SITL config (its vehicles section)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for every vehicle to confirm")


def run(args) -> int:
    from swarm.config.load import load_vehicles
    from swarm.vehicles.mavlink.link import VehicleLink, mavlink

    vehicles, key, gcs = load_vehicles(args.config)
    links = [VehicleLink(a, v.mavlink, v.sysid, v.compid, gcs_sysid=gcs, gcs_compid=191, baud=v.baud, signing_key=key)
             for a, v in vehicles.items()]
    confirmed: set[str] = set()
    deadline = time.monotonic() + args.timeout
    sent_at = 0.0
    first = time.monotonic()
    while time.monotonic() < deadline and len(confirmed) < len(links):
        if time.monotonic() - sent_at > 0.1:
            for link in links:
                if link.name not in confirmed:
                    link.heartbeat()
                    link.disarm(force=True)
                    link.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1)
            sent_at = time.monotonic()
        time.sleep(0.01)
        for link in links:
            link.poll()
            s = link.state
            if s.heartbeat_t is not None and s.heartbeat_t > first and not s.armed:
                confirmed.add(link.name)
    for link in links:
        state = "stopped (reports disarmed)" if link.name in confirmed else "NOT CONFIRMED (no disarmed heartbeat)"
        print(f"vehicle {link.name} (sysid {link.sysid}, {link.endpoint}): {state}")
        link.close()
    return 0 if len(confirmed) == len(links) else 1
