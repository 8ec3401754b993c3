"""One simulated vehicle's MAVLink 2 face, following ArduCopter's conventions (docs/sitl.md, "MAVLink face").

`MavlinkVehicle` owns one UDP socket bound to its port and one pymavlink ``MAVLink`` codec.  It
answers whoever last sent it a valid message (plus an optional fixed ground-station address),
parses what it receives (robustly: malformed bytes are counted, never raised), and turns commands
into targets of the shared `VehicleBank` row it flies.  All timing is simulated time: the runner
calls :meth:`tick` every control period with the bank's clock.

Flight behaviour follows the Crazyflie (velocity targets do not hold position; takeoff and landing
are ramps of a position target); the MAVLink face follows ArduCopter (modes, acks, refusals,
GUID_TIMEOUT, the GCS and battery failsafes, SET_POSITION_TARGET_LOCAL_NED frames and masks).
"""
from __future__ import annotations

import hashlib
import math
import socket
import struct
import time
import types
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
MODE_NAMES = {STABILIZE: "STABILIZE", 1: "ACRO", ALT_HOLD: "ALT_HOLD", AUTO: "AUTO", GUIDED: "GUIDED",
              LOITER: "LOITER", RTL: "RTL", 7: "CIRCLE", LAND: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
              15: "AUTOTUNE", 16: "POSHOLD", BRAKE: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
              21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE",
              27: "AUTO_RTL", 28: "TURTLE"}
SUPPORTED_MODES = {STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, BRAKE}
ARMABLE_MODES = {STABILIZE, ALT_HOLD, GUIDED, LOITER}  # Mode::allows_arming
GUIDED_FLAG_MODES = {AUTO, GUIDED, RTL, LOITER, BRAKE}  # GCS_MAVLINK_Copter::base_mode (4.5)

FORCE_ARM_CODE = 2989  # GCS_MAVLINK::magic_force_arm_value (skip arming checks)
FORCE_DISARM_CODE = 21196  # GCS_MAVLINK::magic_force_disarm_value (disarm in flight)
REBOOT_WHILE_ARMED_CODE = 20190226  # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param6
PEER_TIMEOUT = 3.0  # s: telemetry also goes to every other sender heard from this recently
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
UNSIGNED_OK = {mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO}  # GCS_Signing.cpp accept_list
SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps count 10 us from it
EARTH_RADIUS = 6378137.0
MAX_DATAGRAM = 8192  # bytes parsed per datagram (a MAVLink frame is at most 280 bytes)
LAND_DETECT_S = 1.0  # ArduCopter LAND_DETECTOR_TRIGGER_SEC
MAX_SANE_VEL = 1000.0  # m/s: GCS_MAVLINK_Copter::sane_vel_or_acc_vector
MAX_FIX = 1e4  # m: a vision / mocap position fix farther than this from the local origin is not fused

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
    "WPNAV_SPEED": (100, P_REAL32, 10, 2000),  # cm/s (Crazyflie-like, not ArduCopter's 1000)
    "WPNAV_SPEED_UP": (50, P_REAL32, 10, 1000),  # cm/s, takeoff climb rate (Crazyflie-like, not 250)
    "WPNAV_SPEED_DN": (50, P_REAL32, 10, 500),  # cm/s (Crazyflie-like, not 150)
    "WP_YAW_BEHAVIOR": (2, P_INT8, 0, 3),
    "RTL_ALT": (100, P_INT32, 20, 300000),  # cm (indoor, not 1500)
    "RTL_LOIT_TIME": (5000, P_INT32, 0, 60000),  # ms
    "BATT_LOW_VOLT": (3.3, P_REAL32, 0.0, 100.0),
    "BATT_CRT_VOLT": (3.1, P_REAL32, 0.0, 100.0),
    "BATT_LOW_TIMER": (10, P_INT8, 0, 120),
    "BATT_FS_LOW_ACT": (0, P_INT8, 0, 7),
    "BATT_FS_CRT_ACT": (0, P_INT8, 0, 7),
    "BATT_CAPACITY": (250, P_INT32, 0, 1_000_000),  # mAh (informational: the airframe file sets the capacity)
    "ARMING_CHECK": (1, P_INT32, 0, 1 << 20),
}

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

# FS_GCS_ENABLE / BATT_FS_*_ACT -> action, without SmartRTL or missions (their fallbacks)
GCS_FS_ACTIONS = {1: "RTL", 2: "RTL", 3: "RTL", 4: "LAND", 5: "LAND", 6: "RTL", 7: "BRAKE"}
BATT_FS_ACTIONS = {1: "LAND", 2: "RTL", 3: "RTL", 4: "LAND", 5: "TERMINATE", 6: "RTL", 7: "BRAKE"}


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
    """Now, in MAVLink 2 signing units (10 us since 2015-01-01; wall clock, as ArduPilot's GPS/RTC time)."""
    return int((time.time() - SIGNING_EPOCH) * 1e5)


def _check_signature(mav, msgbuf, src_system: int, src_component: int) -> bool:
    """MAVLink 2 signature check as the C library does it (bound to a codec, replaces pymavlink's).

    pymavlink's version records a new stream's timestamp *before* verifying the signature, so one
    forged frame with a future timestamp locks the real sender out; here nothing is recorded unless
    the signature verifies, and a stream's timestamp must then strictly increase (no replay)."""
    sg = mav.signing
    link_id = msgbuf[-13]
    tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    ts = tlow + (thigh << 32)
    key = (link_id, src_system, src_component)
    last = sg.stream_timestamps.get(key)
    if last is not None and ts <= last:
        return False  # replayed or old
    if last is None and ts + 6000 * 1000 < sg.timestamp:
        return False  # a new stream more than a minute behind our clock
    digest = hashlib.sha256(sg.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if digest != bytes(msgbuf[-6:]):
        return False
    sg.stream_timestamps[key] = ts
    sg.timestamp = max(sg.timestamp, ts)
    return True


def _int(x: float, lo: int, hi: int) -> int:
    """``x`` rounded and clamped into an integer field's range (NaN -> 0): telemetry never fails to pack."""
    return int(min(max(round(x), lo), hi)) if math.isfinite(x) else 0


I16, I32 = (-(1 << 15), (1 << 15) - 1), (-(1 << 31), (1 << 31) - 1)


def _finite(*xs) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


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
        self.peers: dict[tuple[str, int], float] = {}
        self.gcs_stream = gcs_stream
        self.signing_key = signing_key
        self.params = {k: float(v[0]) for k, v in PARAM_TABLE.items()}
        self.params["SYSID_THISMAV"] = float(spec.sysid)
        self.params.update({k: float(v) for k, v in params.items()})
        self.m_ned = fr.world_to_ned(spec.heading_offset)[0]  # world -> local NED
        self.origin = np.asarray(spec.start, float).copy()
        self.stats = dict(rx=0, tx=0, bad=0, rejected_signature=0, ignored_other_sysid=0, dropped_in=0,
                          dropped_out=0, oversize=0, errors=0, rejected_fix=0)
        self.last_error: str | None = None
        self._in_queue: list[tuple[float, bytes, tuple[str, int]]] = []
        self._out_queue: list[_Out] = []
        self.events: list[tuple[float, str]] = []
        self.boot(self.sw.t)

    # ------------------------------------------------------------------ state
    def boot(self, t: float) -> None:
        """Power-on (also after a reboot): STABILIZE, disarmed, fresh codec and streams; SYSID_THISMAV
        (and every other parameter) keeps its last set value, as in EEPROM."""
        self.boot_t = t
        self.rebooting_until = -1.0
        self.reboot_requested_at: float | None = None
        self.mav = mavlink.MAVLink(None, srcSystem=int(self.params["SYSID_THISMAV"]), srcComponent=self.spec.compid)
        self.mav.robust_parsing = True
        if self.signing_key is not None:
            self.mav.signing.secret_key = self.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = signing_timestamp()
            self.mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in UNSIGNED_OK
            self.mav.check_signature = types.MethodType(_check_signature, self.mav)
        self.mode = STABILIZE
        self.armed = False
        self.airborne = False  # motors producing thrust (ArduCopter: not land_complete)
        self.nav = "idle"  # idle | hold | velocity | posvel | accel | takeoff | land | rtl
        self.nav_t = t
        self.hold_pos = self.bank.pos[self.i].copy()
        self.vel_target = np.zeros(3)  # world, for posvel / accel
        self.acc_target = np.zeros(3)
        self.takeoff_alt = 0.0
        self.land_z = 0.0
        self.rtl_phase = ""
        self.touchdown_t: float | None = None
        self.ground_since = t
        self.vel_cmd_t = -1e9
        self.vel_zeroed = False
        # home: with a (emulated) GPS fix ArduPilot sets home at boot; arming resets it
        self.home: np.ndarray | None = self.bank.pos[self.i].copy() if self.sw.spec.emulate_gps else None
        self.gcs_last_hb: float | None = None
        self.gcs_failsafe = False
        self.batt_low_since: float | None = None
        self.batt_failsafe = False
        self.batt_critical = False
        self.intervals = {name: (1.0 / hz if hz > 0 else None) for name, hz in DEFAULT_RATES_HZ.items()}
        self.next_due = {name: t for name in DEFAULT_RATES_HZ}
        self._param_names = sorted(self.params)
        self.bank.disarm(self.i)

    @property
    def sysid(self) -> int:
        """The system id in use (SYSID_THISMAV as it was at boot; a new value takes effect at reboot)."""
        return int(self.mav.srcSystem)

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
        if link.down(t) or (link.loss > 0 and self.rng.random() < link.loss):
            self.stats["dropped_in"] += 1
            return
        if link.latency > 0:
            self._in_queue.append((t + link.latency, data, addr))
            return
        self._handle_datagram(data, addr, t)

    def _handle_datagram(self, data: bytes, addr: tuple[str, int], t: float) -> None:
        if t < self.rebooting_until:
            return
        if len(data) > MAX_DATAGRAM:
            self.stats["oversize"] += 1
            data = data[:MAX_DATAGRAM]
        mav = self.mav
        # a UDP datagram is a frame boundary: a truncated frame never swallows the next datagram
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - malformed bytes must never stop a vehicle
            self.stats["bad"] += 1
            msgs = []
        if mav.buf_len() > 0:
            self.stats["bad"] += 1  # truncated frame at the end of the datagram
        mav.buf = bytearray()
        mav.buf_index = 0
        for msg in msgs:
            try:
                self._dispatch(msg, addr, t)
            except Exception as exc:  # noqa: BLE001 - a value a handler could not use is dropped, counted
                self._error(msg, exc)

    def _error(self, msg, exc: Exception) -> None:
        """A handler (or an encoder) raised: never fatal; counted in ``stats["errors"]``, the last one kept."""
        self.stats["errors"] += 1
        self.last_error = f"{msg.get_type()}: {type(exc).__name__}: {exc}"

    def _send(self, msg) -> None:
        if self.sw.t < self.rebooting_until:
            return
        if self.signing_key is not None:  # keep the signing clock at least at real time (ArduPilot: GPS time)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp())
        try:
            buf = msg.pack(self.mav)
        except Exception as exc:  # noqa: BLE001
            self._error(msg, exc)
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
        if self.spec.link.down(self.sw.t) or (self.spec.link.loss > 0 and self.rng.random() < self.spec.link.loss):
            self.stats["dropped_out"] += 1
            return
        dests = [self.peer] if self.peer is not None else []
        if len(self.peers) > 1:
            now = self.sw.t
            for addr, seen in list(self.peers.items()):
                if now - seen > PEER_TIMEOUT:
                    del self.peers[addr]
                elif addr not in dests:
                    dests.append(addr)
        if self.gcs_stream is not None and self.gcs_stream not in dests:
            dests.append(self.gcs_stream)
        for addr in dests:
            try:
                self.sock.sendto(buf, addr)
                self.stats["tx"] += 1
            except (OSError, OverflowError):
                pass  # nobody listening (ICMP unreachable), or an impossible address: keep flying

    def flush_queues(self, t: float) -> None:
        if self._in_queue:
            due = [q for q in self._in_queue if q[0] <= t + 1e-9]
            self._in_queue = [q for q in self._in_queue if q[0] > t + 1e-9]
            for _, data, addr in due:
                self._handle_datagram(data, addr, t)
        if self._out_queue:
            due = [q for q in self._out_queue if q.due <= t + 1e-9]
            self._out_queue = [q for q in self._out_queue if q.due > t + 1e-9]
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

    def _dispatch(self, msg, addr: tuple[str, int], t: float) -> None:
        mid = msg.get_msgId()
        if mid < 0:  # MAVLink_bad_data: bad CRC, junk, or a signature that does not verify
            reason = getattr(msg, "reason", "")
            if "signature" in str(reason).lower():
                self.stats["rejected_signature"] += 1
            else:
                self.stats["bad"] += 1
            return
        if isinstance(msg, mavlink.MAVLink_unknown):  # a message id this dialect does not know
            self.stats["bad"] += 1
            return
        self.stats["rx"] += 1
        self.peer = addr  # answer whoever last sent a valid (and, with a key, signed) message
        self.peers[addr] = t  # ... and every other sender heard from in the last PEER_TIMEOUT s (a second GCS,
        # `swarm estop` from another terminal), as a telemetry radio broadcasts to every ground station
        self.sw.record_in(self, msg)
        name = msg.get_type()
        if name == "HEARTBEAT":
            if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
                self.gcs_last_hb = t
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

    def _run_command(self, msg, p: list[float], frame: int | None, t: float) -> None:
        try:
            result = self._command(msg.command, p, t, frame)
        except Exception as exc:  # noqa: BLE001 - a value the handler could not use: refuse, do not go silent
            self._error(msg, exc)
            result = FAILED
        self._ack(msg.command, result, msg)

    def _on_command_long(self, msg, t: float) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._run_command(msg, p, None, t)

    def _on_command_int(self, msg, t: float) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z]
        self._run_command(msg, p, msg.frame, t)

    def _command(self, cmd: int, p: list[float], t: float, frame: int | None) -> int:
        M = mavlink
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return self.arm(force=p[1] == FORCE_ARM_CODE)
            if p[0] == 0.0:
                return self.disarm(p[1] == FORCE_DISARM_CODE, "GCS")
            return UNSUPPORTED
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._set_mode_common(p[0], p[1], "GCS")
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if frame is not None and frame not in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                return DENIED
            return self.takeoff(p[6], must_navigate=p[2] == 0.0)
        if cmd == M.MAV_CMD_NAV_LAND:
            return self.set_mode(LAND, "GCS land command")
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.set_mode(RTL, "GCS RTL command")
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self.set_mode(LOITER, "GCS loiter command")
        if cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if _finite(p[0]) and p[0] > 0.5:
                self.disarm(True, "flight termination")
                return ACCEPTED
            return FAILED
        if cmd == M.MAV_CMD_CONDITION_YAW:
            return self._condition_yaw(p)
        if cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if p[0] not in (1.0, 3.0):
                return UNSUPPORTED
            if self.armed and p[5] != REBOOT_WHILE_ARMED_CODE:
                self.statustext("Reboot: disarm first")
                return FAILED
            self.reboot_requested_at = t  # after the ack has gone out
            return ACCEPTED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1])
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = MSG_NAMES.get(int(p[0])) if _finite(p[0]) else None
            if name is None:
                return FAILED
            iv = self.intervals[name]
            self._send(self.mav.message_interval_encode(int(p[0]), -1 if iv is None else int(round(iv * 1e6))))
            return ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            name = MSG_NAMES.get(int(p[0])) if _finite(p[0]) else None
            if name is None:
                return FAILED
            self._send_named(name, t)
            return ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p[0] != 1.0:
                return FAILED
            self._send_named("AUTOPILOT_VERSION", t)
            return ACCEPTED
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            if self.home is None:
                return FAILED
            self._send_named("HOME_POSITION", t)
            return ACCEPTED
        return UNSUPPORTED

    def _set_mode_common(self, base_mode: float, custom_mode: float, reason: str) -> int:
        """GCS_MAVLINK::_set_mode_common: only custom modes; unknown or refused -> FAILED."""
        if not _finite(base_mode) or not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        if not _finite(custom_mode) or custom_mode < 0:
            return FAILED
        return self.set_mode(int(custom_mode), reason)

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        """GCS_MAVLINK::set_message_interval: 0 = default, -1 = stop, < 1 ms = 1 ms, > 60 s = 60 s."""
        name = MSG_NAMES.get(int(msg_id)) if _finite(msg_id) else None
        if name is None:
            return DENIED
        if not _finite(interval_us):
            return FAILED
        if interval_us == 0:
            hz = DEFAULT_RATES_HZ[name]
            self.intervals[name] = 1.0 / hz if hz > 0 else None
        elif interval_us == -1:
            self.intervals[name] = None
        else:
            self.intervals[name] = min(max(interval_us, 1000.0), 60e6) * 1e-6
        self.next_due[name] = self.sw.t
        return ACCEPTED

    def _condition_yaw(self, p: list[float]) -> int:
        """MAV_CMD_CONDITION_YAW: param1 angle 0..360 deg, param3 direction for a relative turn, param4 1 = relative."""
        if not (_finite(p[0], p[3]) and 0.0 <= p[0] <= 360.0 and p[3] in (0.0, 1.0)):
            return FAILED
        if self.airborne and self.mode == GUIDED:
            yaw_ned = math.radians(p[0])
            if p[3] == 1.0:
                direction = -1.0 if _finite(p[2]) and p[2] < 0 else 1.0
                yaw_ned = float(self.sw.yaw_ned[self.i]) + direction * yaw_ned
            self.bank._set_yaw(np.array([self.i]), fr.yaw_world_from_ned(yaw_ned, self.spec.heading_offset), None)
        return ACCEPTED

    def _on_request_data_stream(self, msg, t: float) -> None:
        groups = STREAM_GROUPS.keys() if msg.req_stream_id == 0 else [msg.req_stream_id]
        for g in groups:
            for name in STREAM_GROUPS.get(g, ()):
                rate = msg.req_message_rate
                self.intervals[name] = 1.0 / rate if (msg.start_stop and rate > 0) else None
                self.next_due[name] = t

    def _on_set_mode(self, msg, t: float) -> None:
        # ArduPilot acks SET_MODE with a COMMAND_ACK for "command" 11 (GCS_MAVLINK::handle_set_mode)
        self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, self._set_mode_common(msg.base_mode, msg.custom_mode, "GCS"), msg)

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
            return  # ArduPilot ignores unknown names and NaN/inf values
        lo, hi = PARAM_TABLE[name][2:] if name in PARAM_TABLE else (-math.inf, math.inf)
        value = float(min(max(msg.param_value, lo), hi))
        if name in PARAM_TABLE and PARAM_TABLE[name][1] != P_REAL32:
            value = float(round(value))
        self.params[name] = value
        self._param_value(name)

    # --- external position
    def _on_vision_position_estimate(self, msg, t: float) -> None:
        self._fuse(np.array([msg.x, msg.y, msg.z]), t)

    def _on_att_pos_mocap(self, msg, t: float) -> None:
        self._fuse(np.array([msg.x, msg.y, msg.z]), t)

    def _fuse(self, p_ned: np.ndarray, t: float) -> None:
        if not self.sw.spec.fuse_vision:
            return
        if not (np.all(np.isfinite(p_ned)) and np.all(np.abs(p_ned) < MAX_FIX)):
            self.stats["rejected_fix"] += 1  # NaN or absurd: not a position (no innovation gate otherwise)
            return
        self.bank.feed_position_fix(self.i, self.origin + self.m_ned.T @ p_ned, t)

    # --- setpoints
    def _on_set_position_target_local_ned(self, msg, t: float) -> None:
        """GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned, on this vehicle's targets."""
        if self.mode != GUIDED:
            return
        M = mavlink
        frame, mask = msg.coordinate_frame, msg.type_mask
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                         M.MAV_FRAME_BODY_OFFSET_NED):
            self._stop("unsupported frame %d" % frame)
            return
        pos_ignore, vel_ignore, acc_ignore = bool(mask & POS_IGNORE), bool(mask & VEL_IGNORE), bool(mask & ACC_IGNORE)
        if mask & FORCE_SET and not acc_ignore:
            self._stop("force set in type_mask 0x%x" % mask)
            return
        pos = np.array([msg.x, msg.y, msg.z], float)
        vel = np.array([msg.vx, msg.vy, msg.vz], float)
        acc = np.array([msg.afx, msg.afy, msg.afz], float)
        if ((not pos_ignore and not np.all(np.isfinite(pos)))
                or (not vel_ignore and not (np.all(np.isfinite(vel)) and np.all(np.abs(vel) < MAX_SANE_VEL)))
                or (not acc_ignore and not (np.all(np.isfinite(acc)) and np.all(np.abs(acc) < MAX_SANE_VEL)))):
            self._stop("non-finite or insane target")
            return
        if pos_ignore and vel_ignore and acc_ignore:
            self._stop("invalid type_mask 0x%x" % mask)
            return
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        yaw_ned_now = float(self.sw.yaw_ned[self.i])
        if body:  # body frames rotate by heading only (ArduCopter's rotate_body_frame_to_NE)
            c, s = math.cos(yaw_ned_now), math.sin(yaw_ned_now)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            pos, vel, acc = rot @ pos, rot @ vel, rot @ acc
        yaw = yaw_rate = None
        if not mask & YAW_IGNORE and math.isfinite(msg.yaw):
            yaw_ned = msg.yaw + (yaw_ned_now if body else 0.0)  # body frames: yaw is relative
            yaw = fr.yaw_world_from_ned(yaw_ned, self.spec.heading_offset)
        elif not mask & YAW_RATE_IGNORE and math.isfinite(msg.yaw_rate):
            yaw_rate = -msg.yaw_rate  # NED yaw rate is clockwise, world counter-clockwise
        if not self.airborne or not self.armed:
            return  # on the ground GUIDED needs a takeoff first (ArduCopter: is_disarmed_or_landed)
        b, i = self.bank, self.i
        if not pos_ignore:
            offset = frame != M.MAV_FRAME_LOCAL_NED
            p_world = (b.est_pos[i] + self.m_ned.T @ pos) if offset else (self.origin + self.m_ned.T @ pos)
            if not vel_ignore:  # position + velocity: the target moves at the velocity (posvel controller)
                v_world = self.m_ned.T @ vel
                if yaw is None and yaw_rate is None:
                    yaw = self._default_yaw(v_world)
                self.hold_pos = p_world
                self.vel_target = v_world
                self.nav = "posvel"
                self.vel_cmd_t = t
                self.vel_zeroed = False
                b.set_position_target(i, p_world, yaw=yaw)
                if yaw_rate is not None:
                    b._set_yaw(np.array([i]), None, yaw_rate)
                return
            if yaw is None and yaw_rate is None:
                d = p_world - b.est_pos[i]
                # the position loop's desired velocity is pos_kp x distance: face it as ArduCopter faces its own
                yaw = self._default_yaw(d * float(b.gp[i, K.G_POS_KP]))
            self.nav = "hold"
            self.hold_pos = p_world
            b.set_position_target(i, p_world, yaw=yaw)
            if yaw_rate is not None:
                b._set_yaw(np.array([i]), None, yaw_rate)
            return
        if not vel_ignore:
            v_world = self.m_ned.T @ vel
            if yaw is None and yaw_rate is None:
                yaw = self._default_yaw(v_world)
            b.set_velocity_target(i, v_world, yaw_rate=yaw_rate, yaw=yaw)
            self.nav = "velocity"
        else:  # acceleration only: the velocity target integrates it (ArduCopter's accel controller)
            self.acc_target = self.m_ned.T @ acc
            if self.nav not in ("velocity", "accel", "posvel"):
                self.vel_target = np.zeros(3)
            elif self.nav == "velocity":
                self.vel_target = b.vel_sp[i].copy()
            b.set_velocity_target(i, self.vel_target, yaw_rate=yaw_rate, yaw=yaw)
            self.nav = "accel"
        self.vel_cmd_t = t
        self.vel_zeroed = False

    def _default_yaw(self, v_world: np.ndarray) -> float | None:
        """WP_YAW_BEHAVIOR != 0: face along the desired horizontal velocity once it exceeds 5 % of WPNAV_SPEED
        (AC_PosControl::calculate_yaw_and_rate_yaw); None keeps the current yaw target."""
        if int(self.params["WP_YAW_BEHAVIOR"]) == 0:
            return None
        if math.hypot(v_world[0], v_world[1]) > 0.05 * self.params["WPNAV_SPEED"] / 100.0:
            return math.atan2(v_world[1], v_world[0])
        return None

    def _stop(self, why: str) -> None:
        """ArduCopter's mode_guided.init(true): stop where it is."""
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
            if self.params["ARMING_CHECK"]:
                if self.gcs_failsafe:
                    self.statustext("PreArm: GCS failsafe on")
                    return FAILED
                if self.bank.battery_voltage[self.i] < self.params["BATT_CRT_VOLT"] or self.batt_failsafe:
                    self.statustext("PreArm: Battery below minimum arming voltage")
                    return FAILED
        self.armed = True
        self.airborne = False
        self.home = self.bank.pos[self.i].copy()
        self.ground_since = self.sw.t
        self.nav = "idle"
        self.event("armed" + (" (forced)" if force else ""))
        self._send_named("HOME_POSITION", self.sw.t)  # ArduPilot sends HOME when it is set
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
            return FAILED  # Copter::set_mode: the mode does not exist (here)
        if mode == self.mode:
            return ACCEPTED  # ArduCopter does not re-init the current mode
        self.mode = mode
        self.event(f"mode {MODE_NAMES[mode]} ({reason})")
        if self.airborne:
            if mode == LAND:
                self._start_land()
            elif mode == RTL:
                self._start_rtl()
            else:
                self._hold_here()  # GUIDED / LOITER / BRAKE / STABILIZE / ALT_HOLD: hold (no RC sticks)
        elif self.armed and mode == LAND:
            self.disarm(False, "LAND on the ground")
        return ACCEPTED

    def takeoff(self, alt: float, must_navigate: bool = True) -> int:
        """Mode::do_user_takeoff: armed, landed, a mode with user takeoff (GUIDED, LOITER; ALT_HOLD unless
        param3 = 0), climbing (alt > 0 above home)."""
        user_takeoff = self.mode in (GUIDED, LOITER) or (self.mode == ALT_HOLD and not must_navigate)
        if not self.armed or self.airborne or not user_takeoff or not _finite(alt) or alt <= 0:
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
        self.bank.set_position_target(self.i, self.hold_pos, yaw=float(self.sw.yaw_world[self.i]))

    def _start_rtl(self) -> None:
        self.nav = "rtl"
        self.rtl_phase = "climb"
        self.nav_t = self.sw.t
        self.hold_pos = self.bank.est_pos[self.i].copy()

    def statustext(self, text: str, severity: int = 4) -> None:
        self._send(self.mav.statustext_encode(severity, text.encode()[:50]))

    # ------------------------------------------------------------------ periodic
    def tick(self, t: float, dt: float) -> None:
        """Called every control period (simulated ``t``): timeouts, ramps, failsafes, telemetry."""
        if t < self.rebooting_until:
            return
        self.flush_queues(t)
        if self.reboot_requested_at is not None:
            self.reboot(t, self.sw.spec.reboot_duration)
            return
        if self.armed:
            self._fly(t, dt)
        self._failsafes(t)
        self._telemetry(t)

    def _fly(self, t: float, dt: float) -> None:
        b, i = self.bank, self.i
        landed = b.is_landed(i)
        home = self.home if self.home is not None else self.origin
        if self.nav == "takeoff":
            target = home[2] + self.takeoff_alt
            climb = self.params["WPNAV_SPEED_UP"] / 100.0
            z = min(target, home[2] + climb * (t - self.nav_t))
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
                if t - self.touchdown_t >= LAND_DETECT_S:
                    self.airborne = False
                    b.disarm(i)
                    self.disarm(False, "landed")
                    return
            else:
                self.touchdown_t = None
        elif self.nav == "rtl":
            self._rtl(t, home)
        elif self.nav in ("velocity", "posvel", "accel"):
            stale = t - self.vel_cmd_t > self.params["GUID_TIMEOUT"]
            if stale and not self.vel_zeroed:
                self.vel_zeroed = True
                self.event("GUID_TIMEOUT: velocity target zeroed")
                self.vel_target = np.zeros(3)
                self.acc_target = np.zeros(3)
                yaw = float(self.sw.yaw_world[i])
                if self.nav == "posvel":
                    b.set_position_target(i, self.hold_pos, yaw=yaw if b.yaw_mode[i] == K.YAW_RATE else None)
                else:
                    b.set_velocity_target(i, [0.0, 0.0, 0.0], yaw=yaw if b.yaw_mode[i] == K.YAW_RATE else None)
            elif not stale and self.nav == "posvel":
                self.hold_pos = self.hold_pos + self.vel_target * dt
                b.pos_sp[i] = self.hold_pos
            elif not stale and self.nav == "accel":
                v = self.vel_target + self.acc_target * dt
                vmax = self.params["WPNAV_SPEED"] / 100.0
                h = math.hypot(v[0], v[1])
                if h > vmax:
                    v[:2] *= vmax / h
                v[2] = min(max(v[2], -self.params["WPNAV_SPEED_DN"] / 100.0), self.params["WPNAV_SPEED_UP"] / 100.0)
                self.vel_target = v
                b.vel_sp[i] = v
        # touchdown outside LAND and takeoff (flown into the floor): land detector -> ground idle
        if self.airborne and self.nav not in ("takeoff", "land"):
            if not landed:
                self.touchdown_t = None
            elif self.touchdown_t is None:
                self.touchdown_t = t
            elif t - self.touchdown_t >= LAND_DETECT_S:
                self.airborne = False
                b.disarm(i)
                self.nav = "idle"
                self.ground_since = t
                self.event("landed")
        if not self.airborne and self.armed:
            delay = self.params["DISARM_DELAY"]
            if delay > 0 and t - self.ground_since >= delay:
                self.disarm(False, "auto-disarm after DISARM_DELAY")

    def _rtl(self, t: float, home: np.ndarray) -> None:
        """ModeRTL: climb to RTL_ALT (if lower), return over home, loiter RTL_LOIT_TIME, land (still RTL)."""
        b, i = self.bank, self.i
        alt = max(float(self.hold_pos[2]), home[2] + self.params["RTL_ALT"] / 100.0)
        p = b.est_pos[i]
        if self.rtl_phase == "climb":
            b.set_position_target(i, [self.hold_pos[0], self.hold_pos[1], alt])
            if p[2] > alt - 0.1:
                self.rtl_phase = "return"
        if self.rtl_phase == "return":
            b.set_position_target(i, [home[0], home[1], alt])
            if math.hypot(p[0] - home[0], p[1] - home[1]) < 0.1:
                self.rtl_phase = "loiter"
                self.nav_t = t
        if self.rtl_phase == "loiter" and t - self.nav_t >= self.params["RTL_LOIT_TIME"] / 1000.0:
            self.event("RTL: final descent")
            self._start_land()

    def _failsafes(self, t: float) -> None:
        # GCS failsafe (Copter::failsafe_gcs_check): only once heartbeats from SYSID_MYGCS have been seen
        fs = int(self.params["FS_GCS_ENABLE"])
        if fs and self.gcs_last_hb is not None:
            lost = t - self.gcs_last_hb > self.params["FS_GCS_TIMEOUT"]
            if lost and not self.gcs_failsafe:
                self.gcs_failsafe = True
                self.event("GCS failsafe")
                self.statustext("GCS Failsafe", 2)
                self._failsafe_action(GCS_FS_ACTIONS.get(fs, "RTL"), "GCS failsafe")
            elif not lost and self.gcs_failsafe:
                self.gcs_failsafe = False
                self.event("GCS failsafe cleared")
        elif self.gcs_failsafe:
            self.gcs_failsafe = False
        # battery failsafe (AP_BattMonitor): low / critical voltage for BATT_LOW_TIMER seconds
        v = float(self.bank.battery_voltage[self.i])
        low, crt = self.params["BATT_LOW_VOLT"], self.params["BATT_CRT_VOLT"]
        level = "critical" if crt > 0 and v < crt else "low" if low > 0 and v < low else None
        if level is None:
            self.batt_low_since = None
            return
        self.batt_low_since = t if self.batt_low_since is None else self.batt_low_since
        if t - self.batt_low_since < self.params["BATT_LOW_TIMER"]:
            return
        if not self.batt_failsafe or (level == "critical" and not self.batt_critical):
            self.batt_failsafe = True
            self.batt_critical = level == "critical"
            self.event(f"battery failsafe {level} ({v:.2f} V)")
            self.statustext(f"Battery 1 is {level} {v:.2f}V", 2)
            act = int(self.params["BATT_FS_CRT_ACT" if level == "critical" else "BATT_FS_LOW_ACT"])
            if act:
                self._failsafe_action(BATT_FS_ACTIONS.get(act, "LAND"), f"battery failsafe {level}")

    def _failsafe_action(self, action: str, reason: str) -> None:
        """Copter::do_failsafe_action after the common checks: nothing when disarmed, disarm on the ground."""
        if not self.armed:
            return
        if not self.airborne:
            self.disarm(True, f"{reason} on the ground")
            return
        if action == "TERMINATE":
            self.disarm(True, reason)
        elif action == "LAND":
            if self.nav != "land":
                self.set_mode(LAND, reason)
        elif action == "RTL":
            if self.mode != LAND:
                self.set_mode(RTL, reason)
        elif action == "BRAKE":
            self.set_mode(BRAKE, reason)

    # ------------------------------------------------------------------ telemetry
    def _telemetry(self, t: float) -> None:
        if self.peer is None and self.gcs_stream is None:
            return
        for name, iv in self.intervals.items():
            if iv is not None and t >= self.next_due[name] - 1e-9:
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
        """lat, lon (degE7) and altitude AMSL (mm) of a local NED position: flat earth about the vehicle's
        start, whose own geodetic position is the configured origin plus its world start offset."""
        lat0, lon0, alt0 = self.sw.spec.origin
        start = self.origin
        lat_s = lat0 + math.degrees(start[1] / EARTH_RADIUS)
        lon_s = lon0 + math.degrees(start[0] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        lat = lat_s + math.degrees(p_ned[0] / EARTH_RADIUS)
        lon = lon_s + math.degrees(p_ned[1] / (EARTH_RADIUS * math.cos(math.radians(lat_s))))
        alt = alt0 + start[2] - p_ned[2]
        return _int(lat * 1e7, -900_000_000, 900_000_000), _int(lon * 1e7, *I32), _int(alt * 1000.0, *I32)


def _pname(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\x00", 1)[0]


# --- message builders ---------------------------------------------------------------------------

def _heartbeat(v: MavlinkVehicle, t: float):
    M = mavlink
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if v.mode in GUIDED_FLAG_MODES:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if v.gcs_failsafe or v.batt_failsafe:  # GCS_MAVLINK_Copter::vehicle_system_status
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if (v.armed and v.airborne) else M.MAV_STATE_STANDBY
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
    return v.mav.global_position_int_encode(v.time_boot_ms(t), lat, lon, alt, _int((home_d - p[2]) * 1000, *I32),
                                            _int(vel[0] * 100, *I16), _int(vel[1] * 100, *I16),
                                            _int(vel[2] * 100, *I16), hdg)


def _gps_raw_int(v: MavlinkVehicle, t: float):
    if not v.sw.spec.emulate_gps:
        return v.mav.gps_raw_int_encode(int(t * 1e6), 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
    p, vel = v.local_ned()
    lat, lon, alt = v.geodetic(p)
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100)) % 36000
    return v.mav.gps_raw_int_encode(int(t * 1e6), 3, lat, lon, alt, 80, 120,
                                    _int(math.hypot(vel[0], vel[1]) * 100, 0, 65534), cog, 16)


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
