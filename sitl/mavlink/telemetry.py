"""The MAVLink face's telemetry: the message encoders and the stream-rate scheduler.

The encoders read a face's `Copter` (mode, arming, failsafes, local NED estimate), the host's
attitude views and the bank's battery, and build pymavlink messages with ArduCopter's field
conventions (GCS_MAVLINK_Copter::base_mode, vehicle_system_status; AP_GPS and AP_AHRS reporting).
Rates follow GCS_MAVLINK::set_message_interval and the legacy REQUEST_DATA_STREAM groups (SRx_*).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .. import kernels as K
from .copter import GUIDED_FLAG_MODES, finite

if TYPE_CHECKING:  # pragma: no cover
    from .codec import FaceView

EARTH_RADIUS = 6378137.0

# Default stream rates (Hz) and the legacy REQUEST_DATA_STREAM groups (ArduPilot's SRx_* sets)
DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0, "ATTITUDE": 10.0, "GLOBAL_POSITION_INT": 5.0,
    "LOCAL_POSITION_NED": 5.0, "VFR_HUD": 4.0, "BATTERY_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0,
    "SYSTEM_TIME": 1.0, "HOME_POSITION": 0.0, "AUTOPILOT_VERSION": 0.0,
}
STREAM_GROUPS = {
    2: ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"),  # EXTENDED_STATUS
    6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),  # POSITION
    10: ("ATTITUDE",),  # EXTRA1
    11: ("VFR_HUD",),  # EXTRA2
    12: ("BATTERY_STATUS", "SYSTEM_TIME"),  # EXTRA3
}
MSG_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255  # reports ArduCopter 4.5.7, official
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION)


class Streams:
    """Per-message intervals (s, None = off) and next due times, in simulated time."""

    def __init__(self, t: float):
        self.intervals = {name: (1.0 / hz if hz > 0 else None) for name, hz in DEFAULT_RATES_HZ.items()}
        self.next_due = {name: t for name in DEFAULT_RATES_HZ}

    def due(self, t: float) -> Iterator[str]:
        """The messages due at ``t`` (each then scheduled one interval on, never into the past)."""
        for name, iv in self.intervals.items():
            if iv is not None and t >= self.next_due[name] - 1e-9:
                yield name
                nd = self.next_due[name] + iv
                self.next_due[name] = nd if nd > t else t + iv

    def set_interval(self, msg_id: float, interval_us: float, t: float) -> int:
        """GCS_MAVLINK::set_message_interval: 0 = default, -1 = stop, < 1 ms = 1 ms, > 60 s = 60 s."""
        name = MSG_NAMES.get(int(msg_id)) if finite(msg_id) else None
        if name is None:
            return 2  # DENIED
        if not finite(interval_us):
            return 4  # FAILED
        if interval_us == 0:
            hz = DEFAULT_RATES_HZ[name]
            self.intervals[name] = 1.0 / hz if hz > 0 else None
        elif interval_us == -1:
            self.intervals[name] = None
        else:
            self.intervals[name] = min(max(interval_us, 1000.0), 60e6) * 1e-6
        self.next_due[name] = t
        return 0  # ACCEPTED

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool, t: float) -> None:
        """REQUEST_DATA_STREAM: a legacy group (0 = all) on at ``rate_hz`` or off."""
        groups = STREAM_GROUPS.keys() if stream_id == 0 else [stream_id]
        for g in groups:
            for name in STREAM_GROUPS.get(g, ()):
                self.intervals[name] = 1.0 / rate_hz if (start and rate_hz > 0) else None
                self.next_due[name] = t


def _int(x: float, lo: int, hi: int) -> int:
    """``x`` rounded and clamped into an integer field's range (NaN -> 0): telemetry never fails to pack."""
    return int(min(max(round(x), lo), hi)) if math.isfinite(x) else 0


I16, I32 = (-(1 << 15), (1 << 15) - 1), (-(1 << 31), (1 << 31) - 1)


def geodetic(v: "FaceView", p_ned: np.ndarray) -> tuple[int, int, int]:
    """lat, lon (degE7) and altitude AMSL (mm) of a local NED position: flat earth about the vehicle's
    start, whose own geodetic position is the configured origin plus its world start offset."""
    lat0, lon0, alt0 = v.host.spec.origin
    start = v.copter.origin
    lat_s = lat0 + math.degrees(start[1] / EARTH_RADIUS)
    lon_s = lon0 + math.degrees(start[0] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
    lat = lat_s + math.degrees(p_ned[0] / EARTH_RADIUS)
    lon = lon_s + math.degrees(p_ned[1] / (EARTH_RADIUS * math.cos(math.radians(lat_s))))
    alt = alt0 + start[2] - p_ned[2]
    return _int(lat * 1e7, -900_000_000, 900_000_000), _int(lon * 1e7, *I32), _int(alt * 1000.0, *I32)


# --- message builders ---------------------------------------------------------------------------

def _heartbeat(v: "FaceView", t: float):
    M = mavlink
    c = v.copter
    base = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    if c.mode in GUIDED_FLAG_MODES:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if c.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if c.gcs_failsafe or c.batt_failsafe:  # GCS_MAVLINK_Copter::vehicle_system_status
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if (c.armed and c.airborne) else M.MAV_STATE_STANDBY
    return v.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, c.mode, status)


SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)  # MAVSDK reads local position OK and armable from these


def _sys_status(v: "FaceView", t: float):
    b, i = v.bank, v.i
    health = SENSORS & ~(mavlink.MAV_SYS_STATUS_SENSOR_BATTERY if v.copter.batt_failsafe else 0)
    return v.mav.sys_status_encode(SENSORS, SENSORS, health, 0, int(b.battery_voltage[i] * 1000),
                                   int(b.battery_current[i] * 100), int(b.battery_remaining[i]), 0, 0, 0, 0, 0, 0)


def _battery_status(v: "FaceView", t: float):
    b, i = v.bank, v.i
    cells = [int(b.battery_voltage[i] * 1000)] + [65535] * 9
    used_mah = int(b.bat[i, K.B_QUSED] / 3.6)  # coulombs -> mAh
    return v.mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                                       cells, int(b.battery_current[i] * 100), used_mah, -1,
                                       int(b.battery_remaining[i]))


def _attitude(v: "FaceView", t: float):
    rpy = v.host.euler_ned[v.i]
    w = v.bank.omega[v.i]
    return v.mav.attitude_encode(v.time_boot_ms(t), rpy[0], rpy[1], rpy[2], w[0], -w[1], -w[2])


def _local_position_ned(v: "FaceView", t: float):
    p, vel = v.copter.local_ned()
    return v.mav.local_position_ned_encode(v.time_boot_ms(t), p[0], p[1], p[2], vel[0], vel[1], vel[2])


def _global_position_int(v: "FaceView", t: float):
    c = v.copter
    p, vel = c.local_ned()
    lat, lon, alt = geodetic(v, p)
    home_d = 0.0 if c.home is None else float((c.m_ned @ (c.home - c.origin))[2])
    hdg = int(round(math.degrees(v.host.euler_ned[v.i, 2]) % 360.0 * 100)) % 36000
    return v.mav.global_position_int_encode(v.time_boot_ms(t), lat, lon, alt, _int((home_d - p[2]) * 1000, *I32),
                                            _int(vel[0] * 100, *I16), _int(vel[1] * 100, *I16),
                                            _int(vel[2] * 100, *I16), hdg)


def _gps_raw_int(v: "FaceView", t: float):
    if not v.host.spec.emulate_gps:
        return v.mav.gps_raw_int_encode(int(t * 1e6), 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
    p, vel = v.copter.local_ned()
    lat, lon, alt = geodetic(v, p)
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100)) % 36000
    return v.mav.gps_raw_int_encode(int(t * 1e6), 3, lat, lon, alt, 80, 120,
                                    _int(math.hypot(vel[0], vel[1]) * 100, 0, 65534), cog, 16)


def _vfr_hud(v: "FaceView", t: float):
    p, vel = v.copter.local_ned()
    _, _, alt = geodetic(v, p)
    hdg = int(round(math.degrees(v.host.euler_ned[v.i, 2]))) % 360
    thr = (int(round(100 * v.bank.motor_thrust[v.i].sum() / (4 * v.bank.ap[v.i, K.A_FMAX])))
           if v.copter.airborne else 0)
    speed = float(math.hypot(vel[0], vel[1]))
    return v.mav.vfr_hud_encode(speed, speed, hdg, thr, alt / 1000.0, -vel[2])


def _extended_sys_state(v: "FaceView", t: float):
    return v.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, v.copter.landed_state)


def _system_time(v: "FaceView", t: float):
    return v.mav.system_time_encode(int((v.host.epoch + t) * 1e6), v.time_boot_ms(t))


def _home_position(v: "FaceView", t: float):
    c = v.copter
    if c.home is None:
        return None
    h = c.m_ned @ (c.home - c.origin)
    lat, lon, alt = geodetic(v, h)
    return v.mav.home_position_encode(lat, lon, alt, h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                      int(t * 1e6))


def _autopilot_version(v: "FaceView", t: float):
    return v.mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                          0x1209, 0x5741, v.sysid, [0] * 18)


BUILDERS: dict[str, Callable] = {
    "HEARTBEAT": _heartbeat, "SYS_STATUS": _sys_status, "BATTERY_STATUS": _battery_status, "ATTITUDE": _attitude,
    "LOCAL_POSITION_NED": _local_position_ned, "GLOBAL_POSITION_INT": _global_position_int,
    "GPS_RAW_INT": _gps_raw_int, "VFR_HUD": _vfr_hud, "EXTENDED_SYS_STATE": _extended_sys_state,
    "SYSTEM_TIME": _system_time, "HOME_POSITION": _home_position, "AUTOPILOT_VERSION": _autopilot_version,
}
