"""Malformed input never stops a vehicle: random bytes, truncated frames, bad CRCs, garbage payloads
with valid CRCs (every field of the messages the face handles drawn at random, NaN and inf included),
huge datagrams, MAVLink 1 frames.  Afterwards the vehicle still flies its control loop and answers a
valid command.  Seeded, a few thousand datagrams."""
from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from face_helpers import ACCEPTED, GUIDED, POS_ONLY, VEL_ONLY, Gcs, sitl, spec

HANDLED = [M.MAVLink_command_long_message, M.MAVLink_command_int_message,
           M.MAVLink_set_position_target_local_ned_message,
           M.MAVLink_param_set_message, M.MAVLink_param_request_read_message, M.MAVLink_param_request_list_message,
           M.MAVLink_set_mode_message, M.MAVLink_request_data_stream_message, M.MAVLink_heartbeat_message,
           M.MAVLink_vision_position_estimate_message, M.MAVLink_att_pos_mocap_message, M.MAVLink_radio_status_message]
COMMANDS = [11, 20, 21, 22, 115, 176, 185, 400, 410, 511, 512, 520, 246, 0, 65535]
SPECIAL_F = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1.0, 1e-45, 21196.0, 2989.0]


def random_scalar(rng, base: str):
    if base in ("float", "double"):
        return float(rng.choice(SPECIAL_F)) if rng.random() < 0.5 else float(rng.normal(0, 1e3))
    if base == "char":
        return bytes([int(rng.integers(0, 256))])
    bits = int("".join(c for c in base if c.isdigit()) or 8)
    signed = base.startswith("int")
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if bits == 64:
        return lo + int(rng.integers(0, 1 << 62)) * ((hi - lo) // (1 << 62))
    return int(rng.integers(lo, hi, endpoint=True))


def random_field(rng, base: str, n: int):
    if n == 0:
        return random_scalar(rng, base)
    if base == "char":
        return bytes(rng.integers(0, 256, n, dtype=np.uint8))
    return [random_scalar(rng, base) for _ in range(n)]


def garbage_message(rng, mav):
    """A message the face handles, every field random; often aimed at the vehicle (sysid 1)."""
    cls = HANDLED[int(rng.integers(len(HANDLED)))]
    vals = {}
    for i, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes)):
        vals[name] = random_field(rng, ftype.replace("_t", ""), cls.array_lengths[cls.orders[i]])
    if "target_system" in vals and rng.random() < 0.8:
        vals["target_system"] = int(rng.choice([0, 1]))
        if "target_component" in vals:
            vals["target_component"] = int(rng.choice([0, 1]))
    if "command" in vals and rng.random() < 0.8:
        vals["command"] = int(rng.choice(COMMANDS))
    if cls is M.MAVLink_param_set_message and rng.random() < 0.7:
        vals["param_id"] = rng.choice([b"GUID_TIMEOUT", b"DISARM_DELAY", b"FS_GCS_ENABLE", b"WPNAV_SPEED", b"X"])
    if cls is M.MAVLink_set_position_target_local_ned_message and rng.random() < 0.7:
        vals["coordinate_frame"] = int(rng.choice([1, 7, 8, 9, 0, 6, 255]))
    msg = cls(**vals)
    return msg.pack(mav, force_mavlink1=bool(rng.random() < 0.2))


def test_fuzz_never_stops_the_vehicle():
    rng = np.random.default_rng(12345)
    sp = spec(1)
    with sitl(sp, speed=20.0) as sw:
        port = sp.vehicles[0].port
        g = Gcs(sw, port)
        g.connect()
        g.guided_takeoff(0.5, settle=0.5)
        face = sw.faces[0]
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fuzz_mav = M.MAVLink(None, srcSystem=77, srcComponent=1)
        valid = g.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(g.mav)
        kinds = {}
        for k in range(3000):
            kind = ["random", "truncated", "badcrc", "garbage", "garbage", "huge", "stx_storm", "nanfields"][k % 8]
            if kind == "random":
                data = bytes(rng.integers(0, 256, int(rng.integers(1, 600)), dtype=np.uint8))
            elif kind == "truncated":
                data = valid[: int(rng.integers(1, len(valid)))]
            elif kind == "badcrc":
                b = bytearray(garbage_message(rng, fuzz_mav))
                b[int(rng.integers(1, len(b)))] ^= 1 << int(rng.integers(8))
                data = bytes(b)
            elif kind == "garbage":
                data = b"".join(garbage_message(rng, fuzz_mav) for _ in range(int(rng.integers(1, 4))))
            elif kind == "huge":
                data = bytes(rng.integers(0, 256, 60000, dtype=np.uint8)) if k % 80 == 5 else valid[:7] * 50
            elif kind == "stx_storm":
                data = bytes([0xFD, 0xFE]) * int(rng.integers(1, 200))
            else:  # NaN / inf in the float fields of setpoints and commands, aimed at the vehicle
                f = [float(rng.choice(SPECIAL_F)) for _ in range(16)]
                if k % 16 < 8:
                    data = fuzz_mav.set_position_target_local_ned_encode(
                        0, 1, 1, int(rng.choice([1, 8])), int(rng.choice([VEL_ONLY, POS_ONLY, 0, 0xFFFF])), *f[:11]
                    ).pack(fuzz_mav)
                else:
                    data = fuzz_mav.command_long_encode(1, 1, int(rng.choice(COMMANDS)), 0, *f[:7]).pack(fuzz_mav)
            kinds[kind] = kinds.get(kind, 0) + 1
            raw.sendto(data, ("127.0.0.1", port))
            if k % 50 == 0:
                g.pump(0.002)  # keep our socket drained
        raw.close()
        g.run(2.0, min_wall=0.2)
        assert sw._thread.is_alive()
        assert face.stats["bad"] > 500 and face.stats["rx"] > 300
        assert face.stats["oversize"] >= 1
        assert face.stats["errors"] == 0, face.last_error  # every garbage value was handled, none raised
        acks = sum(1 for _, _, m in sw.sent if m == M.MAVLINK_MSG_ID_COMMAND_ACK)
        assert acks > 200  # the garbage reached the command handlers (and was answered)
        t0 = sw.t
        g.run(1.0)
        assert sw.t > t0 + 0.9  # the simulation keeps running
        # whatever the fuzz did (it may have rebooted it, changed its parameters or its sysid for the
        # next boot), the vehicle answers a valid command addressed to it
        if face.rebooting_until > sw.t:
            g.run(face.rebooting_until - sw.t + 0.5)
        assert g.cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED, target=face.sysid) == ACCEPTED
        n = len(g.log)
        assert g.cmd(M.MAV_CMD_REQUEST_MESSAGE, 148, target=face.sysid) == ACCEPTED
        assert g.wait("AUTOPILOT_VERSION", since=n)
        g.close()


@pytest.mark.parametrize("field", ["vx", "x", "yaw", "yaw_rate", "afx"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_setpoint_fields_in_use_stop_or_are_ignored(field, value):
    """A NaN/inf in a used field stops the vehicle (holds position), never reaches the controller."""
    sp = spec(1)
    with sitl(sp, speed=20.0) as sw:
        g = Gcs(sw, sp.vehicles[0].port)
        g.connect()
        g.guided_takeoff(0.5, settle=0.5)
        kw = dict(vel=[0.3, 0.0, 0.0], pos=[0.0, 0.0, -0.5], acc=[0.0, 0.0, 0.0], yaw=0.0, yaw_rate=0.0)
        mask = {"vx": VEL_ONLY, "x": POS_ONLY, "yaw": VEL_ONLY & ~(1 << 10), "yaw_rate": VEL_ONLY & ~(1 << 11),
                "afx": 0b0000_1100_0011_1111}[field]
        if field in ("vx", "afx"):
            kw["vel" if field == "vx" else "acc"][0] = value
        elif field == "x":
            kw["pos"][0] = value
        else:
            kw[field] = value
        g.setpoint(1, mask, **kw)
        g.run(2.0)
        b = sw.bank
        assert np.all(np.isfinite(b.pos_sp[0])) and np.all(np.isfinite(b.vel_sp[0]))
        assert np.isfinite(b.yaw_sp_deg[0]) and np.isfinite(b.yaw_rate_sp_deg[0])
        assert np.all(np.isfinite(b.pos[0])) and b.pos[0, 2] > 0.3 and sw.faces[0].armed
        assert g.cmd(M.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
        g.close()
