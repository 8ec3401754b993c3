"""The in-flight failsafes as check objects over the daemon's stacked state (docs/daemon.md "Failsafes").

Each check reads the stacked arrays (mocap ages and poses, the fleet's state) and either does nothing,
acts on single vehicles (a brake, a warning), or raises :class:`Abort`, which the daemon turns into
landing everything (except ``exclude``), optionally braking first, or a motor stop.  The geometry is
in `swarm/flight/safety.py` (pure functions); what each check costs is what it runs on: mocap ages,
brakes, geofence and separation every loop pass; links, arming, battery and heading at 20 Hz of the
run clock, since they change with 1-10 Hz telemetry.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from swarm.flight.phases import FLYING, STEERING, Phase
from swarm.flight.safety import brake_mask, closest_pair, fence_breaches, heading_disagreement_deg

if TYPE_CHECKING:  # pragma: no cover
    from swarm.flight.daemon import FlightDaemon


class Abort(Exception):
    """A failsafe or a refusal during flight: land all (except ``exclude``), optionally braking first."""

    def __init__(self, reason: str, exclude: tuple[int, ...] = (), brake: bool = False, estop: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.exclude = exclude
        self.brake = brake
        self.estop = estop


class ClockStall:
    """The SITL's clock stopped: no SYSTEM_TIME-like time sample from any vehicle for max(3 s, link_timeout)."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        last = d.clock.last_sample_wall
        wall = d.mono()
        if last is not None and wall - last > max(3.0, d.lim.link_timeout):
            raise Abort(f"no SYSTEM_TIME from any vehicle for {wall - last:.1f} s (wall): every link is lost")


class LinkLoss:
    """A vehicle silent for limits.link_timeout of the run clock (which stops with a stalled SITL, so only
    this link's own silence counts): land the others; it lands by its own GCS failsafe."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        heard = d.fleet.heard_t
        for v in d.vehicles:
            hb = heard[v.k]
            if math.isnan(hb) or now - d.clock.at(hb) > d.lim.link_timeout:
                raise Abort(f"link to vehicle {v.agent} lost (no heartbeat for {d.lim.link_timeout:g} s): "
                            "landing the others; it lands by its GCS failsafe", exclude=(v.k,))


class DisarmedInFlight:
    """A vehicle that reports disarmed while it should fly (an emergency stop, a reboot)."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        if d.phase not in FLYING or d.dry_run:
            return
        armed = d.fleet.armed
        for v in d.vehicles:
            if not armed[v.k]:
                raise Abort(f"vehicle {v.agent} disarmed in flight (emergency stop or a reboot?): landing the others",
                            exclude=(v.k,))


class LowBattery:
    """A battery below limits.low_battery_voltage: land all."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        if d.dry_run:
            return
        volt = d.fleet.voltage
        low = d.lim.low_battery_voltage
        for v in d.vehicles:
            if volt[v.k] < low:
                raise Abort(f"vehicle {v.agent}: battery {volt[v.k]:.2f} V below {low:g} V")


class HeadingDisagreement:
    """Each vehicle's reported heading against its rigid body's, through its fixed offset h (stacked):
    a warning (every 5 s per vehicle) beyond limits.heading_warn, land all beyond limits.heading_limit."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        if d.phase != Phase.FORMATION or d.dry_run:
            return
        lost = now - d.seen > d.lim.mocap_timeout
        h = np.array([v.h for v in d.vehicles], dtype=float)
        dh = heading_disagreement_deg(d.fleet.heading_world(h), d.quat)
        dh[lost | ~np.isfinite(dh)] = 0.0
        worst = int(np.argmax(dh))
        if dh[worst] > d.lim.heading_limit:
            raise Abort(f"vehicle {d.vehicles[worst].agent}: heading disagrees with its rigid body by "
                        f"{dh[worst]:.0f} deg")
        for k in np.flatnonzero(dh > d.lim.heading_warn):
            v = d.vehicles[k]
            if now - v.heading_warned > 5.0:
                v.heading_warned = now
                d.event("warning", f"vehicle {v.agent}: heading disagrees with its rigid body by {dh[k]:.1f} deg")


class MocapLoss:
    """A rigid body unseen for limits.mocap_land_timeout: land all. Unseen for limits.mocap_timeout: its
    vehicle brakes while the daemon steers it by velocity, and in the formation phase so does every
    follower that senses it (its bearing is gone); released when the poses are back."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        age = now - d.seen
        if np.any(age > d.lim.mocap_land_timeout):
            names = [d.f.ids[k] for k in np.flatnonzero(age > d.lim.mocap_land_timeout)]
            raise Abort(f"mocap lost rigid body(ies) of {', '.join(names)} for {d.lim.mocap_land_timeout:g} s")
        lost = age > d.lim.mocap_timeout
        # brake only where the daemon flies the vehicles by velocity: in takeoff / hover / fix_frames they
        # hold (or climb) on their own, and a hold target would cut a takeoff short
        brake = brake_mask(lost, d.sees, steering=d.phase in STEERING, observers=d.phase == Phase.FORMATION)
        if brake.any() or any(v.braking for v in d.vehicles):
            for v in d.vehicles:
                if brake[v.k]:
                    d.brake(v, "mocap lost" if lost[v.k] else "a neighbour's mocap is lost")
                elif v.braking:
                    d.release(v)


class Geofence:
    """A known position outside limits.geofence: brake, land all."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        if d.dry_run or d.phase not in FLYING:
            return
        lost = now - d.seen > d.lim.mocap_timeout
        out = fence_breaches(d.pos, d.lim.geofence_min, d.lim.geofence_max, known=~lost)
        if out.size:
            raise Abort(f"geofence breach by vehicle(s) {', '.join(d.f.ids[k] for k in out)}", brake=True)


class Separation:
    """Two vehicles closer than limits.min_separation: brake, land all."""

    def __call__(self, d: "FlightDaemon", now: float) -> None:
        if d.dry_run or d.phase not in FLYING:
            return
        i, j, dist = closest_pair(d.pos)
        if dist < d.lim.min_separation:
            raise Abort(f"vehicles {d.f.ids[i]} and {d.f.ids[j]} {dist:.3f} m apart "
                        f"(limits.min_separation {d.lim.min_separation:g} m)", brake=True)


#: every loop pass (cheap, stacked)
EVERY_PASS = (MocapLoss(), Geofence(), Separation())
#: at 20 Hz of the run clock (telemetry-rate state), in this order
TELEMETRY_RATE = (ClockStall(), LinkLoss(), DisarmedInFlight(), LowBattery(), HeadingDisagreement())
TELEMETRY_PERIOD = 0.05  # s of the run clock


def check_failsafes(d: "FlightDaemon", now: float) -> None:
    """Run the checks due now (nothing while landing)."""
    if d.landing:
        return
    if d.timers.due("link_checks", d.clock.wall_interval(TELEMETRY_PERIOD)):
        for check in TELEMETRY_RATE:
            check(d, now)
    for check in EVERY_PASS:
        check(d, now)
