"""MAVSDK-Python 4.x (the native binding, `mavsdk==4.1.0`) flies a SITL vehicle: connect, arm, take off
to 1 m, 3 s of 0.3 m/s forward body-frame velocity in offboard, land, disarm.

The vehicle starts with a world yaw of 0.5 rad and a heading offset of 1.2 rad (its local NED frame is the
world turned by 1.2 rad), so "forward" is neither the world x axis nor the local north: the expected
direction is computed here from those two numbers, independently of the face's frame code.

The SITL runs in real time (speed 1) because MAVSDK's own timeouts and its 20 Hz setpoint resend are wall
time; the test's own waits (settle, the 3 s of flight, the coast) are on the SITL's clock (``sw.t``), so a
busy machine does not stretch the flight (the travel was over a wall-clock sleep).
Tolerance on the travel: the velocity loop rises in ~0.3 s (10-90 %, tests/sitl/test_sitl_control.py),
i.e. it lags the command by about 2 zeta / omega_n ~ 0.24 s -> ~0.07 m lost at the start and coasted back
after the stop; the drag-limited value after 3 s is ~96 % of the command (-0.04 m); setpoints and
telemetry are quantised by MAVSDK's 50 ms resend and the 5 Hz LOCAL_POSITION_NED.  So 0.9 m +- 0.15 m
along the heading and < 0.05 m across it.
"""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from conftest import require  # noqa: E402  (tests/conftest.py)

mavsdk = require("mavsdk")  # a required component: missing, the session fails
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync  # noqa: E402

from client_helpers import one_vehicle_spec, running  # noqa: E402

START_YAW = 0.5  # rad, world (counter-clockwise from +x east)
HEADING_OFFSET = 1.2  # rad: local NED = world rotated by this about z
SPEED = 0.3  # m/s forward
FLY_S = 3.0


async def _wait(getter, pred, timeout, what):
    deadline = time.monotonic() + timeout
    while True:
        v = await getter()
        if pred(v):
            return v
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not reached in {timeout} s, last value {v!r}")
        await asyncio.sleep(0.05)


async def _sim_sleep(sw, dt: float) -> None:
    """Sleep ``dt`` seconds of the SITL's clock (not of the wall: a busy machine oversleeps the wall)."""
    t_end = sw.t + dt
    while sw.t < t_end:
        await asyncio.sleep(0.005)


async def _flight(port: int, sw) -> dict:
    out: dict = {}
    truth = lambda: sw.bank.pos[0].copy()  # noqa: E731
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK saw no autopilot"
        out["sysid"] = await system.get_system_id()
        out["autopilot"] = await system.autopilot_type()
        out["vehicle"] = await system.vehicle_type()
        action, offboard, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        h = await _wait(tel.health, lambda h: h.is_local_position_ok and h.is_armable, 10, "health")
        out["health"] = vars(h)
        out["mode0"], out["armed0"], out["in_air0"] = await tel.flight_mode(), await tel.armed(), await tel.in_air()

        await action.set_takeoff_altitude(1.0)
        await action.arm()
        out["armed1"] = await _wait(tel.armed, bool, 5, "armed")
        await action.takeoff()  # DO_SET_MODE GUIDED + NAV_TAKEOFF 1 m
        out["in_air1"] = await _wait(tel.in_air, bool, 10, "in_air")
        await _wait(tel.position, lambda p: p.relative_altitude_m > 0.9, 15, "0.9 m")
        await _wait(tel.landed_state, lambda s: s == LandedState.IN_AIR, 10, "takeoff complete")
        await _sim_sleep(sw, 1.0)  # settle at 1 m
        out["mode_air"] = await tel.flight_mode()
        out["alt_air"] = (await tel.position()).relative_altitude_m
        out["yaw_deg"] = (await tel.attitude_euler()).yaw_deg
        p0 = (await tel.position_velocity_ned()).position
        out["truth_takeoff"] = truth()
        out["truth_home"] = sw.faces[0].home.copy()
        out["home_ok"] = (await tel.health()).is_home_position_ok  # HOME_POSITION is set at arming

        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await offboard.set_velocity_body(VelocityBodyYawspeed(SPEED, 0.0, 0.0, 0.0))
        await _sim_sleep(sw, FLY_S)  # FLY_S of the SITL's time: the travel is SPEED x FLY_S whatever the load
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        out["offboard_active"] = await offboard.is_active()
        out["mode_offboard"] = await tel.flight_mode()
        await _sim_sleep(sw, 1.5)  # stop, coast out, one more LOCAL_POSITION_NED
        p1 = (await tel.position_velocity_ned()).position
        out["truth_after"] = truth()
        out["d_ned"] = np.array([p1.north_m - p0.north_m, p1.east_m - p0.east_m, p1.down_m - p0.down_m])
        await offboard.stop()  # -> BRAKE (MAVSDK: HOLD)
        out["mode_hold"] = await _wait(tel.flight_mode, lambda f: f == FlightMode.HOLD, 5, "HOLD")

        await action.land()  # NAV_LAND -> LAND mode
        out["mode_land"] = await _wait(tel.flight_mode, lambda f: f == FlightMode.LAND, 5, "LAND")
        await _wait(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 20, "on ground")
        try:
            await action.disarm()  # the vehicle may already have auto-disarmed after touchdown
        except Exception as exc:  # noqa: BLE001
            out["disarm_error"] = repr(exc)
        out["armed_end"] = await _wait(tel.armed, lambda a: not a, 5, "disarmed")
        out["in_air_end"] = await tel.in_air()
        out["truth_end"] = truth()
        out["events"] = [e[2] for e in sw.events]
    return out


def test_mavsdk_takeoff_offboard_body_velocity_land():
    spec = one_vehicle_spec(start_yaw=START_YAW, heading_offset=HEADING_OFFSET)
    with running(spec, speed=1.0) as sw:
        r = asyncio.run(asyncio.wait_for(_flight(spec.vehicles[0].port, sw), 60))
    print({k: v for k, v in r.items() if k != "health"})

    assert r["sysid"] == 1 and r["autopilot"].name == "ARDUPILOT" and r["vehicle"].name == "MULTICOPTER"
    # on the ground: STABILIZE, disarmed, not in air
    assert r["mode0"] == FlightMode.STABILIZED and r["armed0"] is False and r["in_air0"] is False
    assert r["armed1"] is True and r["in_air1"] is True
    # the climb: MAVSDK's relative altitude and the truth both ~1 m above home
    assert r["mode_air"] == FlightMode.OFFBOARD  # ArduCopter GUIDED decodes as OFFBOARD
    # 1 s after the climb the firmware's z position integrator (wound up during the 0.5 m/s ramp) still
    # holds the vehicle ~8 cm high (test_step_response.py: peak 1.09 m, back within 1 cm of 1 m by 10 s)
    assert 0.95 < r["alt_air"] < 1.12, r["alt_air"]
    assert r["alt_air"] == pytest.approx(r["truth_takeoff"][2] - r["truth_home"][2], abs=0.02)
    assert r["health"]["is_local_position_ok"] and r["health"]["is_armable"] and r["home_ok"]

    # the heading MAVSDK reports is the NED yaw the start yaw and heading offset imply
    yaw_ned = math.pi / 2 - (START_YAW - HEADING_OFFSET)  # clockwise from local north
    assert abs((r["yaw_deg"] - math.degrees(yaw_ned) + 180) % 360 - 180) < 2.0, r["yaw_deg"]

    # travel along the heading, in MAVSDK's local NED positions ...
    u_ned = np.array([math.cos(yaw_ned), math.sin(yaw_ned)])  # forward in (north, east)
    d = r["d_ned"]
    along, across = d[:2] @ u_ned, d[0] * -u_ned[1] + d[1] * u_ned[0]
    assert abs(along - SPEED * FLY_S) < 0.15, (along, d)
    assert abs(across) < 0.05, (across, d)
    assert abs(d[2]) < 0.1  # level flight (velocity mode holds no altitude: the takeoff overshoot relaxes)
    # ... and in the world truth: along the vehicle's world yaw, not along world x or local north
    dw = r["truth_after"] - r["truth_takeoff"]
    u_w = np.array([math.cos(START_YAW), math.sin(START_YAW)])
    print(f"MAVSDK: along heading {along:.3f} m, across {across:.3f} m (truth along {dw[:2] @ u_w:.3f} m), "
          f"altitude {r['alt_air']:.3f} m, yaw {r['yaw_deg']:.1f} deg")
    assert abs(dw[:2] @ u_w - SPEED * FLY_S) < 0.15, dw
    assert abs(dw[0] * -u_w[1] + dw[1] * u_w[0]) < 0.05, dw
    assert r["offboard_active"] is True and r["mode_offboard"] == FlightMode.OFFBOARD
    assert r["mode_hold"] == FlightMode.HOLD and r["mode_land"] == FlightMode.LAND
    # landed and disarmed: on the floor, motors off
    assert r["armed_end"] is False and r["in_air_end"] is False
    assert r["truth_end"][2] == pytest.approx(0.0, abs=1e-6)
    assert any("takeoff to 1.00 m" in e for e in r["events"])
