"""One simulated vehicle's MAVLink 2 face, following ArduCopter's conventions (docs/sitl.md).

`MavlinkVehicle` owns one UDP socket bound to its port and one pymavlink ``MAVLink`` codec.  It
answers whoever last sent to it (plus an optional fixed ground-station address), parses what it
receives (robustly: malformed bytes are counted, never raised), and turns commands into targets of
the shared `VehicleBank` row it flies.  All timing is simulated time: the runner calls
:meth:`tick` every control period with the bank's clock.

Flight behaviour follows the Crazyflie (velocity targets do not hold position; takeoff and landing
are ramps of a position target); the MAVLink face follows ArduCopter (modes, acks, refusals,
GUID_TIMEOUT, the GCS failsafe, SET_POSITION_TARGET_LOCAL_NED frames and masks).
"""
from __future__ import annotations

import hashlib
import math
import socket
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import frames as fr
from . import kernels as K
from .spec import VehicleSpec

if TYPE_CHECKING:  # pragma: no cover
    from .runner import SitlSwarm

# ArduCopter flight modes (custom_mode numbers)
STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 2, 3, 4, 5, 6, 9, 17
MODE_NAMES = {STABILIZE: "STABILIZE", ALT_HOLD: "ALT_HOLD", AUTO: "AUTO", GUIDED: "GUIDED", LOITER: "LOITER",
              RTL: "RTL", LAND: "LAND", BRAKE: "BRAKE"}
SUPPORTED_MODES = {STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, BRAKE}
ARMABLE_MODES = {STABILIZE, ALT_HOLD, GUIDED, LOITER}
GUIDED_FLAG_MODES = {AUTO, GUIDED, RTL, LOITER}

FORCE_ARM_CODE = 21196
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
UNSIGNED_OK = {mavlink.MAVLINK_MSG_ID_RADIO_STATUS, 166}  # ArduPilot's accept list (166: RADIO)
SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps count 10 us from it
EARTH_RADIUS = 6378137.0

# type_mask bits (POSITION_TARGET_TYPEMASK)
POS_IGNORE, VEL_IGNORE, ACC_IGNORE = 0b111, 0b111 << 3, 0b111 << 6
FORCE_SET, YAW_IGNORE, YAW_RATE_IGNORE = 1 << 9, 1 << 10, 1 << 11

# Parameters (ArduCopter names): name -> (default, MAV_PARAM_TYPE, min, max)
P_INT8, P_INT16, P_INT32, P_REAL32 = 2, 4, 6, 9
PARAM_TABLE: dict[str, tuple[float, int, float, float]] = {
    "SYSID_THISMAV": (1, P_INT16, 1, 255),
    "SYSID_MYGCS": (255, P_INT16, 1, 255),
    "GUID_TIMEOUT": (3.0, P_REAL32, 0.1, 5.0),
    "FS_GCS_ENABLE": (0, P_INT8, 0, 7),
    "FS_GCS_TIMEOUT": (5.0, P_REAL32, 2.0, 120.0),
    "DISARM_DELAY": (10, P_INT8, 0, 127),
    "LAND_SPEED": (50, P_INT16, 30, 200),  # cm/s
    "WPNAV_SPEED_UP": (50, P_REAL32, 10, 1000),  # cm/s, takeoff climb rate (Crazyflie-like, not 250)
    "WP_YAW_BEHAVIOR": (2, P_INT8, 0, 3),
    "RTL_ALT": (100, P_INT32, 20, 300000),  # cm
    "BATT_LOW_VOLT": (3.3, P_REAL32, 0.0, 100.0),
    "BATT_CRT_VOLT": (3.1, P_REAL32, 0.0, 100.0),
    "BATT_LOW_TIMER": (10, P_INT8, 0, 120),
    "BATT_FS_LOW_ACT": (0, P_INT8, 0, 5),
    "BATT_CAPACITY": (250, P_INT32, 0, 1_000_000),  # mAh
    "ARMING_CHECK": (1, P_INT32, 0, 1 << 20),
}

# Default stream rates (Hz) and the legacy REQUEST_DATA_STREAM groups (ArduPilot's SRx_* sets)
DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0, "ATTITUDE": 10.0, "GLOBAL_POSITION_INT": 5.0,
    "LOCAL_POSITION_NED": 5.0, "VFR_HUD": 4.0, "BATTERY_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0,
    "SYSTEM_TIME": 1.0, "HOME_POSITION": 0.0, "AUTOPILOT_VERSION": 0.0,
}
STREAM_GROUPS = {
    2: ("SYS_STATUS", "GPS_RAW_INT"),  # EXTENDED_STATUS
    6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),  # POSITION
    10: ("ATTITUDE",),  # EXTRA1
    11: ("VFR_HUD",),  # EXTRA2
    12: ("BATTERY_STATUS", "SYSTEM_TIME", "EXTENDED_SYS_STATE"),  # EXTRA3
}
MSG_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255  # reports ArduCopter 4.5.7, official
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


def signing_key_from_text(text: str) -> bytes:
    """32-byte key from 64 hex digits, else SHA-256 of the passphrase (MAVProxy's `signing setup`)."""
    t = text.strip()
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    return hashlib.sha256(t.encode()).digest()


def signing_timestamp() -> int:
    return int((time.time() - SIGNING_EPOCH) * 1e5)


@dataclass
class _Out:
    due: float
    data: bytes


class MavlinkVehicle:
    """ArduCopter-like MAVLink endpoint for row ``index`` of the swarm's `VehicleBank`."""

    def __init__(self, swarm: "SitlSwarm", index: int, spec: VehicleSpec, params: dict[str, float],
                 signing_key: bytes | None, gcs_stream: tuple[str, int] | None, rng: np.random.Generator):
        self.sw = swarm
        self.bank = swarm.bank
        self.i = index
        self.spec = spec
        self.rng = rng
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((spec.host, spec.port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.gcs_stream = gcs_stream
        self.signing_key = signing_key
        self.params = {k: float(v[0]) for k, v in PARAM_TABLE.items()}
        self.params["SYSID_THISMAV"] = float(spec.sysid)
        self.params.update({k: float(v) for k, v in params.items()})
        self.m_ned = fr.world_to_ned(spec.heading_offset)[0]  # world -> local NED
        self.origin = np.asarray(spec.start, float).copy()
        self.stats = dict(rx=0, tx=0, bad=0, rejected_signature=0, ignored_other_sysid=0, dropped_in=0, dropped_out=0)
        self._in_queue: list[tuple[float, bytes, tuple[str, int]]] = []
        self._out_queue: list[_Out] = []
        self.events: list[tuple[float, str]] = []
        self.boot(self.sw.t)

    # ------------------------------------------------------------------ state
    def boot(self, t: float) -> None:
        """Power-on (also after a reboot): STABILIZE, disarmed, no home, fresh codec and streams."""
        self.boot_t = t
        self.rebooting_until = -1.0
        self.mav = mavlink.MAVLink(None, srcSystem=int(self.params["SYSID_THISMAV"]), srcComponent=self.spec.compid)
        self.mav.robust_parsing = True
        if self.signing_key is not None:
            self.mav.signing.secret_key = self.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = signing_timestamp()
            self.mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in UNSIGNED_OK
        self.mode = STABILIZE
        self.armed = False
        self.airborne = False  # the bank row is armed (motors producing thrust)
        self.nav = "idle"  # idle | hold | velocity | takeoff | land | rtl
        self.nav_t = t
        self.hold_pos = self.bank.pos[self.i].copy()
        self.takeoff_alt = 0.0
        self.land_z = 0.0
        self.touchdown_t: float | None = None
        self.ground_since = t
        self.vel_cmd_t = -1e9
        self.vel_zeroed = False
        self.home: np.ndarray | None = None
        self.gcs_last_hb: float | None = None
        self.gcs_failsafe = False
        self.batt_low_since: float | None = None
        self.batt_failsafe = False
        self.intervals = {name: (1.0 / hz if hz > 0 else None) for name, hz in DEFAULT_RATES_HZ.items()}
        self.next_due = {name: t for name in DEFAULT_RATES_HZ}
        self._param_names = sorted(self.params)
        self.bank.disarm(self.i)

    @property
    def sysid(self) -> int:
        return int(self.params["SYSID_THISMAV"])

    def event(self, text: str) -> None:
        self.events.append((self.sw.t, text))
        self.sw.log_event(self.spec.name, text)

    def reboot(self, t: float, duration: float) -> None:
        self.event("reboot")
        self.boot(t)
        self.rebooting_until = t + duration
        self.boot_t = t + duration

    # ------------------------------------------------------------------ I/O
    def receive(self, data: bytes, addr: tuple[str, int], t: float) -> None:
        """A datagram arrived on the socket (wall time now, simulated time ``t``)."""
        link = self.spec.link
        if link.loss > 0 and self.rng.random() < link.loss:
            self.stats["dropped_in"] += 1
            return
        if link.latency > 0:
            self._in_queue.append((t + link.latency, data, addr))
            return
        self._handle_datagram(data, addr, t)

    def _handle_datagram(self, data: bytes, addr: tuple[str, int], t: float) -> None:
        if t < self.rebooting_until:
            return
        self.peer = addr
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - malformed bytes must never stop a vehicle
            self.stats["bad"] += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return
        for msg in msgs:
            try:
                self._dispatch(msg, t)
            except Exception:  # noqa: BLE001 - a bad field value (NaN, out of range) is dropped, counted
                self.stats["bad"] += 1

    def _send(self, msg) -> None:
        if self.sw.t < self.rebooting_until:
            return
        try:
            buf = msg.pack(self.mav)
        except Exception:  # noqa: BLE001
            self.stats["bad"] += 1
            return
        self.mav.seq = (self.mav.seq + 1) % 256
        self.mav.total_packets_sent += 1
        link = self.spec.link
        if link.latency > 0:
            self._out_queue.append(_Out(self.sw.t + link.latency, buf))
        else:
            self._transmit(buf)
        self.sw.record_out(self, buf)

    def _transmit(self, buf: bytes) -> None:
        if self.spec.link.loss > 0 and self.rng.random() < self.spec.link.loss:
            self.stats["dropped_out"] += 1
            return
        for addr in (self.peer, self.gcs_stream):
            if addr is not None:
                try:
                    self.sock.sendto(buf, addr)
                    self.stats["tx"] += 1
                except OSError:
                    pass  # nobody listening (ICMP unreachable): keep flying

    def flush_queues(self, t: float) -> None:
        if self._in_queue:
            due = [q for q in self._in_queue if q[0] <= t]
            self._in_queue = [q for q in self._in_queue if q[0] > t]
            for _, data, addr in due:
                self._handle_datagram(data, addr, t)
        if self._out_queue:
            due = [q for q in self._out_queue if q.due <= t]
            self._out_queue = [q for q in self._out_queue if q.due > t]
            for q in due:
                self._transmit(q.data)

    # ------------------------------------------------------------------ dispatch
    def _for_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.sysid):
            self.stats["ignored_other_sysid"] += 1
            return False
        tc = getattr(msg, "target_component", 0)
        return tc in (0, self.spec.compid)

    def _dispatch(self, msg, t: float) -> None:
        mid = msg.get_msgId()
        if mid < 0:  # MAVLink_bad_data: bad CRC, junk, or a signature that does not verify
            reason = getattr(msg, "reason", "")
            if "signature" in str(reason).lower():
                self.stats["rejected_signature"] += 1
            else:
                self.stats["bad"] += 1
            return
        self.stats["rx"] += 1
        self.sw.record_in(self, msg)
        name = msg.get_type()
        if name == "HEARTBEAT":
            if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
                self.gcs_last_hb = t
                if self.gcs_failsafe:
                    self.gcs_failsafe = False
                    self.event("GCS heartbeat back: failsafe cleared")
            return
        if not self._for_me(msg):
            return
        handler = getattr(self, f"_on_{name.lower()}", None)
        if handler is not None:
            handler(msg, t)

    # ------------------------------------------------------------------ commands
    def _ack(self, command: int, result: int, msg=None) -> None:
        ts = msg.get_srcSystem() if msg is not None else 0
        tc = msg.get_srcComponent() if msg is not None else 0
        self._send(self.mav.command_ack_encode(command, result, 0, 0, ts, tc))

    def _on_command_long(self, msg, t: float) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._ack(msg.command, self._command(msg.command, p, t, msg), msg)

    def _on_command_int(self, msg, t: float) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z]
        self._ack(msg.command, self._command(msg.command, p, t, msg), msg)

    def _command(self, cmd: int, p: list[float], t: float, msg) -> int:
        M = mavlink
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_ARM_CODE) < 0.5
            return self.arm(force) if p[0] > 0.5 else self.disarm(force, "GCS")
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return UNSUPPORTED
            return self.set_mode(int(p[1]), "GCS")
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return self.takeoff(p[6])
        if cmd == M.MAV_CMD_NAV_LAND:
            return self.set_mode(LAND, "GCS land command") if self.armed else FAILED
        if cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if p[0] > 0.5:
                self.disarm(True, "flight termination")
            return ACCEPTED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1])
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = MSG_NAMES.get(int(p[0]))
            if name is None:
                return FAILED
            iv = self.intervals[name]
            self._send(self.mav.message_interval_encode(int(p[0]), -1 if iv is None else int(iv * 1e6)))
            return ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return self._send_named(MSG_NAMES.get(int(p[0])), t)
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._send_named("AUTOPILOT_VERSION", t)
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            return self._send_named("HOME_POSITION", t)
        return UNSUPPORTED

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        name = MSG_NAMES.get(msg_id)
        if name is None or not math.isfinite(interval_us):
            return FAILED
        if interval_us < 0:
            self.intervals[name] = None
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ[name]
            self.intervals[name] = 1.0 / hz if hz > 0 else None
        else:
            self.intervals[name] = max(interval_us * 1e-6, 0.001)
        self.next_due[name] = self.sw.t
        return ACCEPTED

    def _on_request_data_stream(self, msg, t: float) -> None:
        groups = STREAM_GROUPS.keys() if msg.req_stream_id == 0 else [msg.req_stream_id]
        for g in groups:
            for name in STREAM_GROUPS.get(g, ()):
                rate = msg.req_message_rate
                self.intervals[name] = 1.0 / rate if (msg.start_stop and rate > 0) else None
                self.next_due[name] = t

    def _on_set_mode(self, msg, t: float) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = UNSUPPORTED
        else:
            result = self.set_mode(int(msg.custom_mode), "GCS")
        self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, msg)

    # --- params
    def _param_value(self, name: str) -> None:
        idx = self._param_names.index(name)
        ptype = PARAM_TABLE[name][1] if name in PARAM_TABLE else P_REAL32
        self._send(self.mav.param_value_encode(name.encode(), float(self.params[name]), ptype,
                                               len(self._param_names), idx))

    def _on_param_request_list(self, msg, t: float) -> None:
        for name in self._param_names:
            self._param_value(name)

    def _on_param_request_read(self, msg, t: float) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                self._param_value(self._param_names[msg.param_index])
            return
        name = _pname(msg.param_id)
        if name in self.params:
            self._param_value(name)

    def _on_param_set(self, msg, t: float) -> None:
        name = _pname(msg.param_id)
        if name not in self.params or not math.isfinite(msg.param_value):
            return  # ArduPilot ignores unknown names
        lo, hi = PARAM_TABLE[name][2:] if name in PARAM_TABLE else (-math.inf, math.inf)
        value = float(min(max(msg.param_value, lo), hi))
        if name in PARAM_TABLE and PARAM_TABLE[name][1] != P_REAL32:
            value = float(round(value))
        self.params[name] = value
        if name == "SYSID_THISMAV":
            self.mav.srcSystem = int(value)
        self._param_value(name)

    # --- external position
    def _on_vision_position_estimate(self, msg, t: float) -> None:
        self._fuse(np.array([msg.x, msg.y, msg.z]), t)

    def _on_att_pos_mocap(self, msg, t: float) -> None:
        self._fuse(np.array([msg.x, msg.y, msg.z]), t)

    def _fuse(self, p_ned: np.ndarray, t: float) -> None:
        if self.sw.spec.fuse_vision and np.all(np.isfinite(p_ned)):
            self.bank.feed_position_fix(self.i, self.origin + self.m_ned.T @ p_ned, t)

    # --- setpoints
    def _on_set_position_target_local_ned(self, msg, t: float) -> None:
        if self.mode != GUIDED or not self.armed:
            return
        frame = msg.coordinate_frame
        mask = msg.type_mask
        M = mavlink
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                         M.MAV_FRAME_BODY_OFFSET_NED):
            self._stop("unsupported frame %d" % frame)
            return
        pos_ignore, vel_ignore = bool(mask & POS_IGNORE), bool(mask & VEL_IGNORE)
        if mask & FORCE_SET or (pos_ignore and vel_ignore):
            self._stop("invalid type_mask 0x%x" % mask)
            return
        pos = np.array([msg.x, msg.y, msg.z], float)
        vel = np.array([msg.vx, msg.vy, msg.vz], float)
        if (not pos_ignore and not np.all(np.isfinite(pos))) or (not vel_ignore and not np.all(np.isfinite(vel))):
            self._stop("non-finite target")
            return
        yaw_ned_now = self.sw.yaw_ned[self.i]
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        if body:  # body frames rotate by heading only (ArduCopter)
            c, s = math.cos(yaw_ned_now), math.sin(yaw_ned_now)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            pos, vel = rot @ pos, rot @ vel
        yaw = yaw_rate = None
        if not mask & YAW_IGNORE and math.isfinite(msg.yaw):
            yaw = fr.yaw_world_from_ned(msg.yaw, self.spec.heading_offset)
        elif not mask & YAW_RATE_IGNORE and math.isfinite(msg.yaw_rate):
            yaw_rate = -msg.yaw_rate  # NED yaw rate is clockwise, world counter-clockwise
        if not self.airborne:
            return  # on the ground GUIDED needs a takeoff first (ArduCopter)
        if not pos_ignore:
            offset = frame != M.MAV_FRAME_LOCAL_NED
            p_world = (self.bank.est_pos[self.i] + self.m_ned.T @ pos) if offset else (self.origin + self.m_ned.T @ pos)
            self.nav = "hold"
            self.hold_pos = p_world
            self.bank.set_position_target(self.i, p_world, yaw=yaw)
            return
        v_world = self.m_ned.T @ vel
        if yaw is None and yaw_rate is None:
            if int(self.params["WP_YAW_BEHAVIOR"]) != 0 and math.hypot(v_world[0], v_world[1]) > 0.1:
                yaw = math.atan2(v_world[1], v_world[0])  # default yaw: face along the velocity
        self.bank.set_velocity_target(self.i, v_world, yaw_rate=yaw_rate, yaw=yaw)
        self.nav = "velocity"
        self.vel_cmd_t = t
        self.vel_zeroed = False

    def _stop(self, why: str) -> None:
        """ArduCopter's guided init(true): stop where it is."""
        self.event(f"guided stop: {why}")
        if self.airborne:
            self._hold_here()

    def _hold_here(self) -> None:
        self.nav = "hold"
        self.hold_pos = self.bank.est_pos[self.i].copy()
        self.bank.set_position_target(self.i, self.hold_pos, yaw=float(self.sw.yaw_world[self.i]))

    # ------------------------------------------------------------------ actions
    def arm(self, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            if self.mode not in ARMABLE_MODES:
                self.statustext("Arm: Mode not armable")
                return FAILED
            if self.bank.battery_voltage[self.i] < self.params["BATT_CRT_VOLT"] and self.params["ARMING_CHECK"]:
                self.statustext("PreArm: Battery below critical voltage")
                return FAILED
        self.armed = True
        self.home = self.bank.pos[self.i].copy()
        self.ground_since = self.sw.t
        self.nav = "idle"
        self.event("armed")
        if self.intervals["HOME_POSITION"] is None:
            self._send_named("HOME_POSITION", self.sw.t)
        return ACCEPTED

    def disarm(self, force: bool, reason: str) -> int:
        if not self.armed:
            return ACCEPTED
        if self.airborne and not force:
            self.statustext("Disarm: vehicle is flying (use force)")
            return FAILED
        self.armed = False
        self.airborne = False
        self.nav = "idle"
        self.bank.disarm(self.i)
        self.event(f"disarmed ({reason})")
        return ACCEPTED

    def set_mode(self, mode: int, reason: str) -> int:
        if mode not in SUPPORTED_MODES:
            return FAILED if mode in MODE_NAMES else UNSUPPORTED
        changed = mode != self.mode
        self.mode = mode
        if changed:
            self.event(f"mode {MODE_NAMES[mode]} ({reason})")
        if self.airborne:
            if mode == LAND:
                self._start_land()
            elif mode == RTL:
                self.nav = "rtl"
                self.nav_t = self.sw.t
            elif changed or self.nav not in ("hold", "velocity", "takeoff"):
                self._hold_here()
        elif self.armed and mode == LAND:
            self.disarm(False, "LAND on the ground")
        return ACCEPTED

    def takeoff(self, alt: float) -> int:
        if not self.armed or self.mode != GUIDED or self.airborne or not math.isfinite(alt) or alt <= 0:
            return FAILED
        self.takeoff_alt = float(alt)
        p = self.bank.pos[self.i].copy()
        self.hold_pos = p
        self.nav = "takeoff"
        self.nav_t = self.sw.t
        self.airborne = True
        self.touchdown_t = None
        self.bank.set_position_target(self.i, p, yaw=float(self.sw.yaw_world[self.i]))
        self.bank.arm(self.i, hold_current=False)
        self.event(f"takeoff to {alt:.2f} m")
        return ACCEPTED

    def _start_land(self) -> None:
        self.nav = "land"
        self.hold_pos = self.bank.est_pos[self.i].copy()
        self.land_z = float(self.hold_pos[2])
        self.touchdown_t = None

    def statustext(self, text: str, severity: int = 4) -> None:
        self._send(self.mav.statustext_encode(severity, text.encode()[:50]))

    # ------------------------------------------------------------------ periodic
    def tick(self, t: float, dt: float) -> None:
        """Called every control period (simulated ``t``): timeouts, ramps, failsafes, telemetry."""
        if t < self.rebooting_until:
            return
        self.flush_queues(t)
        if self.armed:
            self._fly(t, dt)
            self._failsafes(t)
        self._telemetry(t)

    def _fly(self, t: float, dt: float) -> None:
        b, i = self.bank, self.i
        landed = bool(b.landed[i])
        if self.nav == "takeoff":
            home_z = self.home[2] if self.home is not None else 0.0
            target = home_z + self.takeoff_alt
            climb = self.params["WPNAV_SPEED_UP"] / 100.0
            z = min(target, home_z + climb * (t - self.nav_t))
            self.hold_pos = np.array([self.hold_pos[0], self.hold_pos[1], z])
            b.pos_sp[i] = self.hold_pos
            if z >= target and b.pos[i, 2] > target - 0.1:
                self.nav = "hold"
                self.event("takeoff complete")
        elif self.nav == "land":
            self.land_z -= self.params["LAND_SPEED"] / 100.0 * dt
            b.set_position_target(i, [self.hold_pos[0], self.hold_pos[1], max(self.land_z, -0.3)])
            if landed:
                self.touchdown_t = t if self.touchdown_t is None else self.touchdown_t
                if t - self.touchdown_t >= 0.5:
                    self.airborne = False
                    b.disarm(i)
                    self.disarm(False, "landed")
                    return
        elif self.nav == "rtl":
            home = self.home if self.home is not None else self.origin
            alt = max(float(b.pos[i, 2]), home[2] + self.params["RTL_ALT"] / 100.0)
            b.set_position_target(i, [home[0], home[1], alt])
            if math.hypot(b.pos[i, 0] - home[0], b.pos[i, 1] - home[1]) < 0.1:
                self.set_mode(LAND, "RTL home")
        elif self.nav == "velocity":
            if t - self.vel_cmd_t > self.params["GUID_TIMEOUT"] and not self.vel_zeroed:
                b.set_velocity_target(i, [0.0, 0.0, 0.0], yaw=float(self.sw.yaw_world[i]))
                self.vel_zeroed = True
                self.event("GUID_TIMEOUT: velocity target zeroed")
        # touchdown outside LAND and takeoff (flown into the floor): back to ground idle after 1 s
        if self.airborne and self.nav not in ("takeoff", "land"):
            if not landed:
                self.touchdown_t = None
            elif self.touchdown_t is None:
                self.touchdown_t = t
            elif t - self.touchdown_t >= 1.0:
                self.airborne = False
                b.disarm(i)
                self.nav = "idle"
                self.ground_since = t
                self.event("landed")
        if not self.airborne and self.armed:
            delay = self.params["DISARM_DELAY"]
            if delay > 0 and t - self.ground_since >= delay:
                self.disarm(False, "auto-disarm after DISARM_DELAY")

    def _failsafes(self, t: float) -> None:
        fs = int(self.params["FS_GCS_ENABLE"])
        if (fs and self.gcs_last_hb is not None and not self.gcs_failsafe
                and t - self.gcs_last_hb > self.params["FS_GCS_TIMEOUT"]):
            self.gcs_failsafe = True
            self.event("GCS failsafe")
            self.statustext("Failsafe: GCS", 2)
            if not self.airborne:
                self.disarm(True, "GCS failsafe on the ground")
            elif fs in (5, 6):
                self.set_mode(LAND, "GCS failsafe")
            elif fs in (1, 2, 3, 4):
                self.set_mode(RTL, "GCS failsafe")
        v = float(self.bank.battery_voltage[self.i])
        low = self.params["BATT_LOW_VOLT"]
        if low > 0 and v < low:
            self.batt_low_since = t if self.batt_low_since is None else self.batt_low_since
            if not self.batt_failsafe and t - self.batt_low_since >= self.params["BATT_LOW_TIMER"]:
                self.batt_failsafe = True
                self.event(f"battery failsafe ({v:.2f} V)")
                self.statustext("Battery 1 is low", 2)
                act = int(self.params["BATT_FS_LOW_ACT"])
                if act == 1 and self.airborne:
                    self.set_mode(LAND, "battery failsafe")
                elif act == 2 and self.airborne:
                    self.set_mode(RTL, "battery failsafe")
        else:
            self.batt_low_since = None

    # ------------------------------------------------------------------ telemetry
    def _telemetry(self, t: float) -> None:
        if self.peer is None and self.gcs_stream is None:
            return
        for name, iv in self.intervals.items():
            if iv is not None and t >= self.next_due[name]:
                self._send_named(name, t)
                nd = self.next_due[name] + iv
                self.next_due[name] = nd if nd > t else t + iv

    def landed_state(self) -> int:
        if not self.armed or not self.airborne:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.nav == "takeoff":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.nav == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _send_named(self, name: str | None, t: float) -> int:
        builder = _BUILDERS.get(name or "")
        if builder is None:
            return FAILED
        msg = builder(self, t)
        if msg is None:
            return FAILED
        self._send(msg)
        return ACCEPTED

    def time_boot_ms(self, t: float) -> int:
        return max(0, int((t - self.boot_t) * 1000.0)) & 0xFFFFFFFF

    def local_ned(self) -> tuple[np.ndarray, np.ndarray]:
        """The vehicle's own estimate in its local NED frame: position (m), velocity (m/s)."""
        b, i = self.bank, self.i
        return self.m_ned @ (b.est_pos[i] - self.origin), self.m_ned @ b.est_vel[i]

    def geodetic(self, p_ned: np.ndarray) -> tuple[int, int, int]:
        """lat, lon (degE7) and altitude AMSL (mm) of a local NED position (flat earth about the origin)."""
        lat0, lon0, alt0 = self.sw.spec.origin
        start = self.origin
        lat_s = lat0 + math.degrees(start[1] / EARTH_RADIUS)
        lon_s = lon0 + math.degrees(start[0] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        lat = lat_s + math.degrees(p_ned[0] / EARTH_RADIUS)
        lon = lon_s + math.degrees(p_ned[1] / (EARTH_RADIUS * math.cos(math.radians(lat_s))))
        alt = alt0 + start[2] - p_ned[2]
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0))


def _pname(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\x00", 1)[0]


# --- message builders ---------------------------------------------------------------------------

def _heartbeat(v: MavlinkVehicle, t: float):
    M = mavlink
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if v.mode in GUIDED_FLAG_MODES:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if v.gcs_failsafe or v.batt_failsafe:
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY
    return v.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, v.mode, status)


SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)  # MAVSDK reads local position OK and armable from these


def _sys_status(v: MavlinkVehicle, t: float):
    b, i = v.bank, v.i
    health = SENSORS & ~(mavlink.MAV_SYS_STATUS_SENSOR_BATTERY if v.batt_failsafe else 0)
    return v.mav.sys_status_encode(SENSORS, SENSORS, health, 0, int(b.battery_voltage[i] * 1000),
                                   int(b.battery_current[i] * 100), int(b.battery_remaining[i]), 0, 0, 0, 0, 0, 0)


def _battery_status(v: MavlinkVehicle, t: float):
    b, i = v.bank, v.i
    cells = [int(b.battery_voltage[i] * 1000)] + [65535] * 9
    used_mah = int(b.bat[i, K.B_QUSED] / 3.6)  # coulombs -> mAh
    return v.mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                                       cells, int(b.battery_current[i] * 100), used_mah, -1,
                                       int(b.battery_remaining[i]))


def _attitude(v: MavlinkVehicle, t: float):
    rpy = v.sw.euler_ned[v.i]
    w = v.bank.omega[v.i]
    return v.mav.attitude_encode(v.time_boot_ms(t), rpy[0], rpy[1], rpy[2], w[0], -w[1], -w[2])


def _local_position_ned(v: MavlinkVehicle, t: float):
    p, vel = v.local_ned()
    return v.mav.local_position_ned_encode(v.time_boot_ms(t), p[0], p[1], p[2], vel[0], vel[1], vel[2])


def _global_position_int(v: MavlinkVehicle, t: float):
    p, vel = v.local_ned()
    lat, lon, alt = v.geodetic(p)
    home_d = 0.0 if v.home is None else float((v.m_ned @ (v.home - v.origin))[2])
    hdg = int(round(math.degrees(v.sw.euler_ned[v.i, 2]) % 360.0 * 100)) % 36000
    return v.mav.global_position_int_encode(v.time_boot_ms(t), lat, lon, alt, int(round((home_d - p[2]) * 1000)),
                                            int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100), hdg)


def _gps_raw_int(v: MavlinkVehicle, t: float):
    if not v.sw.spec.emulate_gps:
        return v.mav.gps_raw_int_encode(int(t * 1e6), 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
    p, vel = v.local_ned()
    lat, lon, alt = v.geodetic(p)
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100)) % 36000
    return v.mav.gps_raw_int_encode(int(t * 1e6), 3, lat, lon, alt, 80, 120, int(math.hypot(vel[0], vel[1]) * 100),
                                    cog, 16)


def _vfr_hud(v: MavlinkVehicle, t: float):
    p, vel = v.local_ned()
    _, _, alt = v.geodetic(p)
    hdg = int(round(math.degrees(v.sw.euler_ned[v.i, 2]))) % 360
    thr = int(round(100 * v.bank.motor_thrust[v.i].sum() / (4 * v.bank.ap[v.i, K.A_FMAX]))) if v.airborne else 0
    speed = float(math.hypot(vel[0], vel[1]))
    return v.mav.vfr_hud_encode(speed, speed, hdg, thr, alt / 1000.0, -vel[2])


def _extended_sys_state(v: MavlinkVehicle, t: float):
    return v.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, v.landed_state())


def _system_time(v: MavlinkVehicle, t: float):
    return v.mav.system_time_encode(int((v.sw.epoch + t) * 1e6), v.time_boot_ms(t))


def _home_position(v: MavlinkVehicle, t: float):
    if v.home is None:
        return None
    h = v.m_ned @ (v.home - v.origin)
    lat, lon, alt = v.geodetic(h)
    return v.mav.home_position_encode(lat, lon, alt, h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                      int(t * 1e6))


def _autopilot_version(v: MavlinkVehicle, t: float):
    return v.mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                          0x1209, 0x5741, v.sysid, [0] * 18)


_BUILDERS: dict[str, Callable] = {
    "HEARTBEAT": _heartbeat, "SYS_STATUS": _sys_status, "BATTERY_STATUS": _battery_status, "ATTITUDE": _attitude,
    "LOCAL_POSITION_NED": _local_position_ned, "GLOBAL_POSITION_INT": _global_position_int,
    "GPS_RAW_INT": _gps_raw_int, "VFR_HUD": _vfr_hud, "EXTENDED_SYS_STATE": _extended_sys_state,
    "SYSTEM_TIME": _system_time, "HOME_POSITION": _home_position, "AUTOPILOT_VERSION": _autopilot_version,
}
