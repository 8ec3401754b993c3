"""The NatNet wire format (NatNet 4.1 and 3.1, as OptiTrack Motive sends it): message ids, packet
builders, bounded decoders, and the Z-up -> Y-up axis change.  The layouts are in docs/natnet.md;
the server that streams them is `sitl.natnet`.

This module must never import `swarm`: the SITL talks to the ground station only through sockets.
"""

from __future__ import annotations

import math
import socket
import struct
from typing import Sequence

import numpy as np

# ---------------------------------------------------------------------------------------------
# Message ids (NatNet SDK, NatNetTypes.h / PacketClient.cpp)
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_DISCONNECTBYTIMEOUT = 11
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_DISCOVERY = 14
NAT_UNRECOGNIZED_REQUEST = 100

DATASET_RIGIDBODY = 1
DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
CLOCK_FREQUENCY = 10_000_000  # ticks per second of the high-resolution timestamps (as Motive)
SUPPORTED_VERSIONS = ((4, 1), (3, 1))
MAX_RATE_HZ = 360.0
SERVER_NAME = "Motive"  # what the client sees as the application name
APP_VERSION = (3, 1, 0, 0)

_HEADER = struct.Struct("<HH")
_RB = struct.Struct("<i3f4ffh")  # id, x y z, qx qy qz qw, mean error, params
RB_SIZE = _RB.size  # 38 bytes


def _version_tuple(v) -> tuple[int, int]:
    if isinstance(v, str):
        parts = v.split(".")
        v = (int(parts[0]), int(parts[1]) if len(parts) > 1 else 0)
    v = (int(v[0]), int(v[1]))
    if v not in SUPPORTED_VERSIONS:
        raise ValueError(f"NatNet version {v[0]}.{v[1]} not supported; use 4.1 or 3.1")
    return v


def _sized(version: tuple[int, int]) -> bool:
    """NatNet >= 4.1 puts a 4-byte byte count after every count in frames and model defs."""
    return version >= (4, 1)


def _packet(message_id: int, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes does not fit a packet")
    return _HEADER.pack(message_id, len(payload)) + payload


def _cstr(s: str) -> bytes:
    b = s.encode("utf-8")
    if b"\0" in b:
        raise ValueError(f"name {s!r} contains a NUL byte")
    return b + b"\0"


# ---------------------------------------------------------------------------------------------
# Packet builders


def server_info_packet(
    version: tuple[int, int] = (4, 1),
    data_port: int = DEFAULT_DATA_PORT,
    multicast: bool = False,
    multicast_group: str = DEFAULT_MULTICAST_GROUP,
    name: str = SERVER_NAME,
    clock_frequency: int = CLOCK_FREQUENCY,
) -> bytes:
    """NAT_SERVERINFO (sServerDescription / sSender_Server): 279-byte payload.

    szName[256], Version[4], NatNetVersion[4], HighResClockFrequency u64, DataPort u16,
    IsMulticast u8, MulticastGroupAddress[4].
    """
    nb = name.encode("utf-8")[:255]
    payload = (
        nb.ljust(256, b"\0")
        + bytes(APP_VERSION)
        + bytes((version[0], version[1], 0, 0))
        + struct.pack("<QH?", clock_frequency, data_port, multicast)
        + socket.inet_aton(multicast_group)
    )
    return _packet(NAT_SERVERINFO, payload)


def model_def_packet(bodies: Sequence[tuple[int, str]], version: tuple[int, int] = (4, 1)) -> bytes:
    """NAT_MODELDEF: one rigid-body description per body (no markers, no parent, zero offset)."""
    out = [struct.pack("<i", len(bodies))]
    for rb_id, name in bodies:
        desc = _cstr(name) + struct.pack("<ii3f", rb_id, -1, 0.0, 0.0, 0.0)
        desc += struct.pack("<i", 0)  # marker count (NatNet >= 3); positions/labels/names follow
        out.append(struct.pack("<i", DATASET_RIGIDBODY))
        if _sized(version):
            out.append(struct.pack("<i", len(desc)))
        out.append(desc)
    return _packet(NAT_MODELDEF, b"".join(out))


def _empty_section(version) -> bytes:
    return struct.pack("<ii", 0, 0) if _sized(version) else struct.pack("<i", 0)


def frame_packet(
    frame_number: int,
    ids: Sequence[int],
    positions: np.ndarray,
    quats_xyzw: np.ndarray,
    tracked: Sequence[bool],
    timestamp: float,
    version: tuple[int, int] = (4, 1),
    mean_errors: Sequence[float] | None = None,
    stamps: tuple[int, int, int] | None = None,
) -> bytes:
    """NAT_FRAMEOFDATA with rigid bodies only (empty marker sets, skeletons, markers, plates).

    `positions` (n,3) and `quats_xyzw` (n,4) are already in the streamed axes; `stamps` are the
    camera mid-exposure, camera-data-received and transmit ticks of the high-resolution clock.
    """
    n = len(ids)
    sized = _sized(version)
    out = [struct.pack("<i", frame_number)]
    out.append(_empty_section(version))  # marker sets
    out.append(_empty_section(version))  # legacy "other" (unlabeled) markers
    rbs = b"".join(
        _RB.pack(
            int(ids[k]),
            *(float(c) for c in positions[k]),
            *(float(c) for c in quats_xyzw[k]),
            0.0 if mean_errors is None else float(mean_errors[k]),
            0x01 if tracked[k] else 0x00,
        )
        for k in range(n)
    )
    out.append(struct.pack("<i", n))
    if sized:
        out.append(struct.pack("<i", len(rbs)))
    out.append(rbs)
    out.append(_empty_section(version))  # skeletons
    if sized:
        out.append(_empty_section(version))  # assets (NatNet 4.1)
    out.append(_empty_section(version))  # labeled markers
    out.append(_empty_section(version))  # force plates
    out.append(_empty_section(version))  # devices
    # suffix
    if stamps is None:
        ticks = max(0, int(round(timestamp * CLOCK_FREQUENCY)))
        stamps = (ticks, ticks, ticks)
    out.append(struct.pack("<IId", 0, 0, float(timestamp)))  # timecode, subframe, timestamp
    out.append(struct.pack("<QQQ", *stamps))
    if version[0] >= 4:
        secs = max(0.0, float(timestamp))
        whole = int(secs)
        out.append(struct.pack("<II", whole, int((secs - whole) * 2**32) & 0xFFFFFFFF))
    out.append(struct.pack("<h", 0))  # frame params (recording / models changed)
    out.append(struct.pack("<i", 0))  # end of data tag
    return _packet(NAT_FRAMEOFDATA, b"".join(out))


# ---------------------------------------------------------------------------------------------
# Decoders (for tests, tools and debugging; bounded: malformed input raises ValueError)


class _Reader:
    def __init__(self, data: bytes):
        self.data = memoryview(data)
        self.pos = 0

    def take(self, fmt: str):
        s = struct.calcsize(fmt)
        if self.pos + s > len(self.data):
            raise ValueError("packet truncated")
        v = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += s
        return v

    def cstr(self) -> str:
        end = bytes(self.data[self.pos :]).find(b"\0")
        if end < 0:
            raise ValueError("unterminated string")
        s = bytes(self.data[self.pos : self.pos + end]).decode("utf-8", "replace")
        self.pos += end + 1
        return s


def _header(packet: bytes, expected: int) -> _Reader:
    r = _Reader(packet)
    mid, nbytes = r.take("<HH")
    if mid != expected:
        raise ValueError(f"message id {mid}, expected {expected}")
    if nbytes != len(packet) - 4:
        raise ValueError(f"header says {nbytes} payload bytes, packet has {len(packet) - 4}")
    return r


def decode_server_info(packet: bytes) -> dict:
    r = _header(packet, NAT_SERVERINFO)
    name = bytes(r.take("<256s")[0]).split(b"\0", 1)[0].decode("utf-8", "replace")
    app = r.take("<4B")
    nn = r.take("<4B")
    freq, data_port, multicast = r.take("<QH?")
    group = socket.inet_ntoa(bytes(r.take("<4B")))
    return dict(name=name, app_version=app, natnet_version=nn, clock_frequency=freq,
                data_port=data_port, multicast=multicast, multicast_group=group)


def decode_model_def(packet: bytes, version: tuple[int, int] = (4, 1)) -> list[tuple[int, str]]:
    r = _header(packet, NAT_MODELDEF)
    (count,) = r.take("<i")
    bodies = []
    for _ in range(count):
        (kind,) = r.take("<i")
        if _sized(version):
            r.take("<i")
        if kind != DATASET_RIGIDBODY:
            raise ValueError(f"dataset type {kind} not decoded here")
        name = r.cstr()
        rb_id, _parent, *_off = r.take("<ii3f")
        (nm,) = r.take("<i")
        r.take(f"<{3 * nm}f{nm}i")
        if version[0] >= 4:
            for _ in range(nm):
                r.cstr()
        bodies.append((rb_id, name))
    return bodies


def decode_frame(packet: bytes, version: tuple[int, int] = (4, 1)) -> dict:
    """Decode a frame built by :func:`frame_packet` (rigid bodies; other sections must be empty)."""
    r = _header(packet, NAT_FRAMEOFDATA)
    sized = _sized(version)

    def empty():
        (c,) = r.take("<i")
        if sized:
            r.take("<i")
        if c:
            raise ValueError("non-empty section not decoded here")

    (frame_number,) = r.take("<i")
    empty()
    empty()
    (n,) = r.take("<i")
    if sized:
        r.take("<i")
    bodies = []
    for _ in range(n):
        rb_id, x, y, z, qx, qy, qz, qw, err, params = r.take("<i3f4ffh")
        bodies.append(dict(id=rb_id, pos=(x, y, z), quat_xyzw=(qx, qy, qz, qw), error=err,
                           tracked=bool(params & 1)))
    empty()
    if sized:
        empty()
    empty()
    empty()
    empty()
    _tc, _tcs, timestamp = r.take("<IId")
    stamps = r.take("<QQQ")
    if version[0] >= 4:
        r.take("<II")
    r.take("<hi")
    return dict(frame_number=frame_number, bodies=bodies, timestamp=timestamp, stamps=stamps)


# ---------------------------------------------------------------------------------------------
# Axes and small quaternion helpers (local: sitl never imports swarm)

_S = math.sqrt(0.5)
# rotation taking Z-up world coordinates to Y-up ones: (x, y, z) -> (x, z, -y), i.e. -90 deg about x
Q_ZUP_TO_YUP = np.array([_S, -_S, 0.0, 0.0])


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def zup_to_yup(pos: np.ndarray, quat_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World Z-up -> Motive Y-up: p -> (x, z, -y); q -> q_c q q_c* (body axes change with it)."""
    pos = np.asarray(pos, dtype=float)
    p = np.stack([pos[..., 0], pos[..., 2], -pos[..., 1]], axis=-1)
    qc = np.broadcast_to(Q_ZUP_TO_YUP, np.shape(quat_wxyz))
    qc_conj = qc * np.array([1.0, -1.0, -1.0, -1.0])
    return p, _qmul(_qmul(qc, np.asarray(quat_wxyz, dtype=float)), qc_conj)

