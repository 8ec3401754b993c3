"""OptiTrack Motive (or the SITL's server) over NatNet 3.x/4.x, received and decoded in this process.

:class:`NatNetSource` is a second OptiTrack source beside :class:`swarm.mocap.live.LiveSource`
(libmotioncapture in a child process). It reads NAT_FRAMEOFDATA datagrams straight from its UDP
socket in the caller's event loop (:meth:`NatNetSource.fileno` / :meth:`NatNetSource.poll`), so a
frame's ``received`` stamp is the datagram's receipt by this process (no pipe hop), and it carries
what libmotioncapture's bindings hide: the server's frame number (``PoseFrame.frame_number``) and
timestamp (:attr:`NatNetSource.last_timestamp`, :attr:`NatNetSource.last_stamps`).

Wire format (NatNet SDK: NatNetTypes.h, PacketClient.cpp, NatNetClient.py; little-endian; ``[..]``
marks what only some versions carry). Every packet is ``u16 message id, u16 payload bytes`` then
the payload:

* NAT_SERVERINFO (1), answer to NAT_CONNECT (0): ``char[256] application name, u8[4] application
  version, u8[4] NatNet version``, then (NatNet >= 3) ``u64 high-resolution clock frequency, u16
  data port, u8 is-multicast, u8[4] multicast group``. Fields beyond the payload are "absent".
* NAT_MODELDEF (5), answer to NAT_REQUEST_MODELDEF (4): ``i32 dataset count``, per dataset ``i32
  type [i32 byte size, NatNet >= 4.1]`` then its description. A rigid body (type 1) starts with
  ``cstr name, i32 streaming id, i32 parent id, f32[3] offset``; the rest (``[f32[4] rotation,
  >= 4.2] i32 markers, f32[3] x markers, i32 x markers, [cstr x markers, >= 4.0]``) is skipped.
  Marker sets (0), skeletons (2), force plates (3), devices (4) and cameras (5) are parsed only to
  be skipped when no byte size is given (NatNet < 4.1).
* NAT_FRAMEOFDATA (7): ``i32 frame number``, then sections, each ``i32 count [i32 byte size,
  NatNet >= 4.1]`` and its items:

  =========================  ===============================================================
  marker sets                cstr name, i32 n, f32[3] x n
  legacy unlabeled markers   f32[3]
  rigid bodies               i32 id, f32 x y z, f32 qx qy qz qw, f32 mean error, i16 params
                             (bit 0 = tracking valid): 38 bytes (NatNet >= 3: no marker lists)
  skeletons                  i32 id, i32 n, rigid body record x n
  assets (NatNet >= 4.1)     i32 id, i32 n, rigid body record x n, i32 m, marker x m
  labeled markers            i32 id, f32[3], f32 size, i16 params, f32 residual: 26 bytes
  force plates, devices      i32 id, i32 channels, per channel i32 n, f32 x n
  =========================  ===============================================================

  and the suffix ``u32 timecode, u32 timecode subframe, f64 timestamp (s), u64 camera
  mid-exposure, u64 camera data received, u64 transmit (ticks of the clock frequency)
  [u32 precision seconds, u32 precision fraction, NatNet >= 4.1], i16 frame params (bit 1 =
  tracked models changed) [i32 end-of-data tag]``.

With NatNet >= 4.1 every section is skipped by its byte size; before that the skipped sections are
walked with ``struct``. The rigid bodies are one ``np.frombuffer`` with a structured dtype (no
Python loop per body). Every read is bounded by the datagram: a malformed, truncated or foreign
datagram raises :class:`NatNetFormatError` in the parsers and is counted in ``NatNetSource.bad``
(never raised) by the source.

Connection (unicast): NAT_CONNECT and the other commands go from the data socket itself, so the
frames arrive on it whichever endpoint the server streams to: the NAT_CONNECT source endpoint
(Motive 3.x, the SDK's NatNetClient.py, the SITL's ``unicast_to="source"``) or the client's address
at the advertised data port (libmotioncapture, the SITL's default ``unicast_to="data_port"``).
When ``data_port`` is not configured, a first NAT_CONNECT from a throw-away socket learns the
advertised port, that socket says NAT_DISCONNECT, and the data socket (bound to the advertised
port) connects again. A NAT_KEEPALIVE goes out every second (Motive drops silent unicast clients).
Multicast: the data socket binds the data port on all interfaces (``SO_REUSEADDR``) and joins the
group on ``interface_ip``; commands use a separate ephemeral socket.

Axes: as :class:`~swarm.mocap.live.LiveSource`, ``up_axis`` says what the server streams ('y' is
Motive's default, the SITL streams 'z'); poses are converted into the Z-up metre world by the
linear maps of :mod:`swarm.mocap.axes` (built once from its functions), quaternions [w, x, y, z]
with w >= 0. Positions are the streamed ones: unlike libmotioncapture, the model definition's
rigid-body offset is not added (the SDK sample does not add it either; the SITL sends zeros).
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from dataclasses import dataclass
from typing import Any, Iterator, Mapping, NamedTuple

import numpy as np

from swarm.errors import ConfigError, UserError
from swarm.mocap import axes
from swarm.mocap.source import PoseFrame

# -- message ids (NatNetTypes.h) ------------------------------------------------------------------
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
NAT_UNRECOGNIZED_REQUEST = 100
#: message ids a NatNet server may send; any other id on the data socket is a foreign datagram
SERVER_MESSAGES = frozenset({NAT_SERVERINFO, NAT_RESPONSE, NAT_MODELDEF, NAT_FRAMEOFDATA,
                             NAT_MESSAGESTRING, 11, 13, NAT_UNRECOGNIZED_REQUEST})

DATASET_MARKERSET, DATASET_RIGIDBODY, DATASET_SKELETON = 0, 1, 2
DATASET_FORCEPLATE, DATASET_DEVICE, DATASET_CAMERA = 3, 4, 5

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
RB_RECORD_SIZE = 38  # i32 id, f32[3] position, f32[4] quaternion, f32 mean error, i16 params
LABELED_MARKER_SIZE = 26  # i32 id, f32[3] position, f32 size, i16 params, f32 residual
#: The model-definition request with the 4-byte descriptor mask (bit 0 marker sets, bit 1 rigid
#: bodies). A libmotioncapture fork reports that Motive 3.1.0.4 ignores a payload-less request and
#: answers this one; the SDK samples send none. Both are sent; the first NAT_MODELDEF wins.
MODELDEF_MASK = 0x3

KEEPALIVE_INTERVAL = 1.0  # s between NAT_KEEPALIVEs (unicast)
MODELDEF_MIN_INTERVAL = 1.0  # s between model-definition refreshes
COMMAND_RETRY = 0.25  # s between repeated handshake requests (UDP may drop one)
RESET_GAP = 1000  # a frame number this far behind the newest is a server restart, not a stale frame
STALE_RESYNC = 3  # this many stale frames in a row: the newest seen was bogus, follow the stream
MAX_DATAGRAMS_PER_POLL = 1024  # bound one poll() under a flood; the socket stays readable
RECV_BUFFER = 65536  # > the largest UDP datagram over IPv4 (65507 bytes)
SOCKET_RCVBUF = 4 << 20  # bytes asked of the kernel (capped by net.core.rmem_max)
QUAT_NORM_TOLERANCE = 1e-2  # a "tracked" quaternion further than this from unit norm is invalid

LABEL = "OptiTrack"
#: keys of the daemon's ``mocap`` section for ``type: natnet``
CONFIG_KEYS = ("type", "bodies", "hostname", "port_command", "multicast", "data_port",
               "interface_ip", "up_axis", "connect_timeout", "frame_timeout", "reconnect")

_HDR = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_II = struct.Struct("<ii")
_III = struct.Struct("<iii")
_RB_DESC = struct.Struct("<ii3f")  # id, parent id, offset
_SUFFIX3 = struct.Struct("<IIdQQQ")  # timecode, subframe, timestamp, 3 high-resolution stamps
_SUFFIX2 = struct.Struct("<IId")  # NatNet < 3: no high-resolution stamps
_I16 = struct.Struct("<h")
_WXYZ = np.array([3, 0, 1, 2])  # NatNet qx qy qz qw -> [w, x, y, z]


class NatNetFormatError(ValueError):
    """A datagram that is not a well-formed NatNet packet of the expected kind and version."""


# ---------------------------------------------------------------------------------------------
# Packets this client sends


def command_packet(message_id: int, payload: bytes = b"") -> bytes:
    """``u16 message id, u16 payload bytes, payload`` (a client request)."""
    return _HDR.pack(message_id, len(payload)) + payload


CONNECT_PACKET = command_packet(NAT_CONNECT, b"Ping\0")  # as the SDK's NatNetClient.py
KEEPALIVE_PACKET = command_packet(NAT_KEEPALIVE)
DISCONNECT_PACKET = command_packet(NAT_DISCONNECT)
MODELDEF_PACKETS = (command_packet(NAT_REQUEST_MODELDEF),
                    command_packet(NAT_REQUEST_MODELDEF, _I32.pack(MODELDEF_MASK)))


# ---------------------------------------------------------------------------------------------
# Parsers (bounded by the datagram; NatNetFormatError for anything malformed)


@dataclass(frozen=True)
class ServerInfo:
    """NAT_SERVERINFO (sSender_Server); None for fields the payload does not carry."""

    name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None

    @property
    def version(self) -> tuple[int, int]:
        return self.natnet_version[0], self.natnet_version[1]


@dataclass(frozen=True)
class RigidBodyDescription:
    """A top-level rigid body of NAT_MODELDEF: streaming id, name, parent id, offset (metres)."""

    id: int
    name: str
    parent_id: int
    offset: tuple[float, float, float]


class NatNetFrame(NamedTuple):
    """One decoded NAT_FRAMEOFDATA. ``bodies`` is a structured array (fields ``id``, ``pos``
    (3,) f32, ``quat`` (4,) f32 as qx qy qz qw, ``error``, ``params``) viewing the packet buffer:
    valid until that buffer is reused."""

    frame_number: int
    bodies: np.ndarray
    timestamp: float
    stamps: tuple[int, int, int] | None  # mid-exposure, data received, transmit (clock ticks)
    params: int  # frame params: bit 0 recording, bit 1 tracked models changed


def _header(data, n: int, expected: int) -> None:
    if n < 4:
        raise NatNetFormatError(f"{n}-byte datagram: shorter than a NatNet header")
    mid, size = _HDR.unpack_from(data, 0)
    if mid != expected:
        raise NatNetFormatError(f"message id {mid}, expected {expected}")
    if size != n - 4:
        raise NatNetFormatError(f"header says {size} payload bytes, datagram has {n - 4}")


def _need(off: int, size: int, end: int) -> None:
    if size < 0 or off + size > end:
        raise NatNetFormatError(f"packet truncated: {size} bytes needed at {off}, {end} in all")


def _count(data, off: int, end: int, item_min: int) -> tuple[int, int]:
    """``i32 count`` at `off`, checked against the bytes left (each item >= `item_min` bytes)."""
    _need(off, 4, end)
    (c,) = _I32.unpack_from(data, off)
    off += 4
    if c < 0 or c * item_min > end - off:
        raise NatNetFormatError(f"count {c} at {off - 4} does not fit the packet")
    return c, off


def _sized(data, off: int, end: int) -> tuple[int, int, int]:
    """NatNet >= 4.1 section head ``i32 count, i32 byte size``: (count, size, offset of items)."""
    _need(off, 8, end)
    c, size = _II.unpack_from(data, off)
    off += 8
    if c < 0 or size < 0 or off + size > end:
        raise NatNetFormatError(f"section of {c} items, {size} bytes at {off - 8} does not fit")
    return c, size, off


def _skip_sized(data, off: int, end: int) -> int:
    """Offset past a NatNet >= 4.1 section (its items skipped by the byte size)."""
    _c, size, off = _sized(data, off, end)
    return off + size


def _cstr_end(data, off: int, end: int) -> int:
    """Offset just past the NUL that ends the string at `off`."""
    z = data.find(b"\0", off, end)
    if z < 0:
        raise NatNetFormatError(f"unterminated string at {off}")
    return z + 1


def _cstr(data, off: int, end: int) -> tuple[str, int]:
    e = _cstr_end(data, off, end)
    return bytes(data[off:e - 1]).decode("utf-8", "replace"), e


def parse_server_info(data, n: int | None = None) -> ServerInfo:
    """NAT_SERVERINFO: name[256], app version u8[4], NatNet version u8[4] (required), then the
    clock frequency u64, data port u16, multicast u8 and group u8[4] when present."""
    n = len(data) if n is None else n
    _header(data, n, NAT_SERVERINFO)
    if n < 4 + 264:
        raise NatNetFormatError(f"NAT_SERVERINFO of {n - 4} payload bytes, at least 264 expected")
    raw = bytes(data[4:4 + 264])
    name = raw[:256].split(b"\0", 1)[0].decode("utf-8", "replace")
    app, natnet = tuple(raw[256:260]), tuple(raw[260:264])
    clock = port = multicast = group = None
    if n >= 4 + 272:
        (clock,) = struct.unpack_from("<Q", data, 268)
    if n >= 4 + 279:
        port, multicast = struct.unpack_from("<H?", data, 276)
        group = socket.inet_ntoa(bytes(data[279:283]))
    return ServerInfo(name, app, natnet, clock, port, multicast, group)


def parse_model_def(data, version: tuple[int, int], n: int | None = None) -> list[RigidBodyDescription]:
    """The top-level rigid bodies of a NAT_MODELDEF (other datasets skipped).

    With NatNet >= 4.1 each dataset is skipped by its byte size. Before, the known dataset types
    are walked; an unknown type cannot be skipped, so the bodies described before it are returned.
    """
    n = len(data) if n is None else n
    _header(data, n, NAT_MODELDEF)
    major, minor = version
    sized = version >= (4, 1)
    count, off = _count(data, 4, n, 8 if sized else 4)
    out: list[RigidBodyDescription] = []
    for _ in range(count):
        _need(off, 4, n)
        (kind,) = _I32.unpack_from(data, off)
        off += 4
        if sized:
            _need(off, 4, n)
            (size,) = _I32.unpack_from(data, off)
            off += 4
            _need(off, size, n)
            if kind == DATASET_RIGIDBODY:
                out.append(_rigid_body_description(data, off, off + size)[0])
            off += size
            continue
        if kind == DATASET_RIGIDBODY:
            desc, off = _rigid_body_description(data, off, n, major)
            out.append(desc)
        elif kind in _DESCRIPTION_SKIPPERS:
            off = _DESCRIPTION_SKIPPERS[kind](data, off, n, major)
        else:
            break  # NatNet < 4.1 gives no size to skip an unknown dataset by
    return out


def _rigid_body_description(data, off: int, end: int,
                            major: int | None = None) -> tuple[RigidBodyDescription, int]:
    """cstr name, i32 id, i32 parent, f32[3] offset; with `major` (unsized versions) also the
    marker lists that follow (NatNet >= 3: i32 n, f32[3] x n, i32 x n; >= 4.0: cstr x n)."""
    name, off = _cstr(data, off, end)
    _need(off, _RB_DESC.size, end)
    rb_id, parent, x, y, z = _RB_DESC.unpack_from(data, off)
    off += _RB_DESC.size
    if major is not None and major >= 3:
        nm, off = _count(data, off, end, 16)
        off += 16 * nm
        if major >= 4:
            for _ in range(nm):
                off = _cstr_end(data, off, end)
    return RigidBodyDescription(rb_id, name, parent, (x, y, z)), off


def _skip_markerset_description(data, off: int, end: int, major: int) -> int:
    off = _cstr_end(data, off, end)
    nm, off = _count(data, off, end, 1)
    for _ in range(nm):
        off = _cstr_end(data, off, end)
    return off


def _skip_skeleton_description(data, off: int, end: int, major: int) -> int:
    off = _cstr_end(data, off, end)
    _need(off, 4, end)
    off += 4  # skeleton id
    nb, off = _count(data, off, end, 1 + _RB_DESC.size)
    for _ in range(nb):
        off = _rigid_body_description(data, off, end, major)[1]
    return off


def _skip_channel_names(data, off: int, end: int) -> int:
    nc, off = _count(data, off, end, 1)
    for _ in range(nc):
        off = _cstr_end(data, off, end)
    return off


def _skip_forceplate_description(data, off: int, end: int, major: int) -> int:
    _need(off, 4, end)
    off = _cstr_end(data, off + 4, end)  # id, serial
    fixed = 4 * (2 + 3 + 144 + 12) + 8  # width, length, origin, 12x12 calibration, 4 corners, 2 types
    _need(off, fixed, end)
    return _skip_channel_names(data, off + fixed, end)


def _skip_device_description(data, off: int, end: int, major: int) -> int:
    _need(off, 4, end)
    off = _cstr_end(data, off + 4, end)  # id, name
    off = _cstr_end(data, off, end)  # serial
    _need(off, 8, end)
    return _skip_channel_names(data, off + 8, end)  # device type, channel data type


def _skip_camera_description(data, off: int, end: int, major: int) -> int:
    off = _cstr_end(data, off, end)
    _need(off, 28, end)
    return off + 28  # f32[3] position, f32[4] orientation


_DESCRIPTION_SKIPPERS = {
    DATASET_MARKERSET: _skip_markerset_description,
    DATASET_SKELETON: _skip_skeleton_description,
    DATASET_FORCEPLATE: _skip_forceplate_description,
    DATASET_DEVICE: _skip_device_description,
    DATASET_CAMERA: _skip_camera_description,
}


# -- frame sections of NatNet < 4.1 (walked; >= 4.1 skips them by their byte size) ---------------


def _skip_marker_sets(data, off: int, end: int) -> int:
    c, off = _count(data, off, end, 5)
    for _ in range(c):
        off = _cstr_end(data, off, end)
        nm, off = _count(data, off, end, 12)
        off += 12 * nm
    return off


def _skip_fixed(data, off: int, end: int, item: int) -> int:
    c, off = _count(data, off, end, item)
    return off + c * item


def _skip_skeletons(data, off: int, end: int) -> int:
    c, off = _count(data, off, end, 8)
    for _ in range(c):
        _need(off, 4, end)
        nb, off = _count(data, off + 4, end, RB_RECORD_SIZE)
        off += nb * RB_RECORD_SIZE
    return off


def _skip_channels(data, off: int, end: int) -> int:
    """Force plates and devices: i32 count, per item i32 id, i32 channels, per channel i32 n, f32 x n."""
    c, off = _count(data, off, end, 8)
    for _ in range(c):
        _need(off, 4, end)
        nc, off = _count(data, off + 4, end, 4)
        for _ in range(nc):
            nf, off = _count(data, off, end, 4)
            off += 4 * nf
    return off


_RUNS = {k: struct.Struct(f"<{k}i") for k in (2, 4, 10)}


def _empty_run(data, off: int, end: int, k: int) -> bool:
    """True when `k` i32 counts of empty sections follow at `off` (one unpack: what a stream of
    rigid bodies only looks like; anything else takes the section-by-section walk)."""
    st = _RUNS[k]
    return off + st.size <= end and not any(st.unpack_from(data, off))


def _skip_sized_run(data, off: int, end: int, k: int) -> int:
    """Offset past `k` NatNet >= 4.1 sections; one unpack when all are empty (byte size 0)."""
    st = _RUNS[2 * k]
    if off + st.size <= end:
        v = st.unpack_from(data, off)
        if not any(v[1::2]) and min(v[0::2]) >= 0:
            return off + st.size
    for _ in range(k):
        off = _skip_sized(data, off, end)
    return off


_RB_DTYPES: dict[int, np.dtype] = {}


def rigid_body_dtype(stride: int = RB_RECORD_SIZE) -> np.dtype:
    """Structured dtype of one rigid-body record (38 bytes, or `stride` with trailing fields)."""
    dt = _RB_DTYPES.get(stride)
    if dt is None:
        dt = np.dtype({"names": ["id", "pos", "quat", "error", "params"],
                       "formats": ["<i4", ("<f4", 3), ("<f4", 4), "<f4", "<i2"],
                       "offsets": [0, 4, 16, 32, 36], "itemsize": stride})
        _RB_DTYPES[stride] = dt
    return dt


def parse_frame(data, version: tuple[int, int], n: int | None = None) -> NatNetFrame:
    """Decode the first `n` bytes of `data` (default: all) as a NAT_FRAMEOFDATA of `version`.

    `data` is bytes or a bytearray (the source passes its receive buffer); the returned rigid
    bodies view it. Raises NatNetFormatError for anything that does not fit the layout.
    """
    n = len(data) if n is None else n
    _header(data, n, NAT_FRAMEOFDATA)
    major = version[0]
    if major < 3:
        raise NatNetFormatError(f"NatNet {version[0]}.{version[1]} frames are not decoded (>= 3.0)")
    sized = version >= (4, 1)
    _need(4, 4, n)
    (frame_number,) = _I32.unpack_from(data, 4)
    off = 8
    if sized:
        off = _skip_sized_run(data, off, n, 2)  # marker sets, legacy unlabeled markers
        nrb, size, off = _sized(data, off, n)
        if nrb:
            stride = size // nrb
            if stride < RB_RECORD_SIZE or stride * nrb != size:
                raise NatNetFormatError(f"{nrb} rigid bodies in {size} bytes")
        elif size:
            raise NatNetFormatError(f"no rigid bodies in {size} bytes")
        else:
            stride = RB_RECORD_SIZE
        rb_off = off
        off += size
        # skeletons, assets, labeled markers, force plates, devices
        off = _skip_sized_run(data, off, n, 5)
    else:
        if _empty_run(data, off, n, 2):  # marker sets, legacy unlabeled markers
            off += 8
        else:
            off = _skip_marker_sets(data, off, n)
            off = _skip_fixed(data, off, n, 12)
        nrb, off = _count(data, off, n, RB_RECORD_SIZE)
        stride, rb_off = RB_RECORD_SIZE, off
        off += nrb * RB_RECORD_SIZE
        if _empty_run(data, off, n, 4):  # skeletons, labeled markers, force plates, devices
            off += 16
        else:
            off = _skip_skeletons(data, off, n)
            off = _skip_fixed(data, off, n, LABELED_MARKER_SIZE)
            off = _skip_channels(data, off, n)  # force plates
            off = _skip_channels(data, off, n)  # devices
    _need(off, _SUFFIX3.size, n)
    _tc, _sub, timestamp, s0, s1, s2 = _SUFFIX3.unpack_from(data, off)
    off += _SUFFIX3.size + (8 if sized else 0)  # [precision seconds, fraction]
    params = _I16.unpack_from(data, off)[0] if off + 2 <= n else 0
    bodies = np.frombuffer(data, dtype=rigid_body_dtype(stride), count=nrb, offset=rb_off)
    return NatNetFrame(frame_number, bodies, timestamp, (s0, s1, s2), params)


# ---------------------------------------------------------------------------------------------
# Axis maps (built once from swarm.mocap.axes: positions and the quaternion conjugation are linear)


def _clean(m: np.ndarray) -> np.ndarray:
    r = np.round(m)
    return np.where(np.abs(m - r) < 1e-12, r, m)


def axis_maps(up_axis: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(P (3, 3), Q (4, 4)) with ``world position = p @ P`` and ``world quaternion = q @ Q``
    ([w, x, y, z]) for a source streaming `up_axis` up; None for 'z' (no change). Rows are the
    images of the basis vectors under :func:`axes.position_to_world` / :func:`axes.quat_to_world`."""
    if axes.check_up_axis(up_axis) == "z":
        return None
    p = _clean(axes.position_to_world(np.eye(3), up_axis, "m"))
    q = _clean(axes.quat_to_world(np.eye(4), up_axis))
    return p, q


def record_maps(up_axis: str) -> np.ndarray:
    """(7, 7) M with ``[position x y z, quaternion w x y z]_world = [x, y, z, qx, qy, qz,
    qw]_record @ M``: NatNet's record order to the project's, through :func:`axis_maps`. M is a
    signed permutation for both up axes: finite values map exactly, and a NaN spoils only its own
    body's row (which is invalid anyway)."""
    m = np.zeros((7, 7))
    maps = axis_maps(up_axis)
    p, q = (np.eye(3), np.eye(4)) if maps is None else maps
    m[:3, :3] = p
    m[3 + _WXYZ, 3:] = q  # the record's qw, qx, qy, qz are the quaternion's w, x, y, z
    return m


class _Plan(NamedTuple):
    """How the records of one id sequence map to rows: record of each row (0 where absent),
    rows present (None: all), ids not described (None: none)."""

    take: np.ndarray
    present: np.ndarray | None
    unknown: np.ndarray | None


class BodyDecoder:
    """Rigid-body records of NAT_FRAMEOFDATA -> stacked world-frame :class:`PoseFrame` rows in a
    fixed body order, without a Python loop per body.

    names: the rigid body names of the rows. up_axis: what the server streams. The streaming id
    -> row map comes from the model definitions (:meth:`describe`); a record whose id they do not
    describe is reported by :meth:`pose_frame`, one described but not among `names` is ignored.
    The map of each record id sequence is built once and cached (Motive streams the same bodies
    in the same order frame after frame), so a frame costs one row gather of the raw records,
    one float32 -> float64 conversion and one (k, 7) @ (7, 7) product for order and axes.
    """

    _PLANS_MAX = 64

    def __init__(self, names: tuple[str, ...], up_axis: str):
        self.names = tuple(names)
        self.matrix = record_maps(up_axis)
        self.ids = np.zeros(0, dtype=np.int32)  # described streaming ids, sorted
        self.rows = np.zeros(0, dtype=np.intp)  # their rows in `names`, -1 if not configured
        self._plans: dict[bytes, _Plan] = {}

    def describe(self, descriptions: Mapping[int, RigidBodyDescription]) -> None:
        row = {name: i for i, name in enumerate(self.names)}
        ids = sorted(descriptions)
        self.ids = np.array(ids, dtype=np.int32)
        self.rows = np.array([row.get(descriptions[i].name, -1) for i in ids], dtype=np.intp)
        self._plans.clear()

    def _plan(self, ids: np.ndarray, key: bytes) -> _Plan:
        k, known = len(self.names), self.ids
        if len(known):
            j = np.minimum(np.searchsorted(known, ids), len(known) - 1)
            hit = known[j] == ids
            rows = np.where(hit, self.rows[j], -1)
        else:
            hit = np.zeros(len(ids), dtype=bool)
            rows = np.full(len(ids), -1)
        take = np.zeros(k, dtype=np.intp)
        present = np.zeros(k, dtype=bool)
        for rec in np.flatnonzero(rows >= 0)[::-1]:  # once per id sequence; the first record wins
            take[rows[rec]], present[rows[rec]] = rec, True
        plan = _Plan(take, None if present.all() else present,
                     None if hit.all() else ids[~hit].copy())
        if len(self._plans) >= self._PLANS_MAX:
            self._plans.clear()
        self._plans[key] = plan
        return plan

    def pose_frame(self, fr: NatNetFrame, t: float,
                   received: float | None) -> tuple[PoseFrame, np.ndarray | None]:
        """(the frame, streaming ids the model definitions do not describe or None).

        valid = tracked (params bit 0), finite, and a unit quaternion to QUAT_NORM_TOLERANCE
        (normalised); rows not streamed are invalid. Quaternions come out [w, x, y, z], w >= 0."""
        rb = fr.bodies
        n, k = len(rb), len(self.names)
        if n == 0:
            nan = np.full((k, 7), np.nan)
            return PoseFrame.from_arrays(t, self.names, nan[:, :3], nan[:, 3:], np.zeros(k, bool),
                                         frame_number=fr.frame_number, received=received), None
        ids = rb["id"]
        key = ids.tobytes()
        plan = self._plans.get(key) or self._plan(ids, key)
        records = rb.view(np.uint8).reshape(n, rb.dtype.itemsize)
        # the rows' x y z qx qy qz qw, gathered into an aligned (k, 7) float32 array, and the low
        # byte of their params (bit 0: tracking valid)
        raw = records[:, 4:32].take(plan.take, axis=0).view("<f4")
        valid = (records[:, 36].take(plan.take) & 1).view(bool)
        finite = np.isfinite(raw)
        if finite.all():
            out = raw @ self.matrix  # float64
        else:
            with np.errstate(invalid="ignore", over="ignore"):  # garbage may hold signalling NaNs
                out = raw @ self.matrix
            valid &= finite.all(axis=1)
        if plan.present is not None:
            valid &= plan.present
        q = out[:, 3:]
        norm = np.sqrt(np.einsum("ij,ij->i", q, q))
        valid &= np.abs(norm - 1.0) < QUAT_NORM_TOLERANCE
        if not valid.all():  # (an untracked body's quaternion may be zero: no 0/0 here)
            norm = np.where(valid, norm, 1.0)
        q /= np.copysign(norm, q[:, 0])[:, None]  # unit, w >= 0 (invalid rows: NaN later)
        frame = PoseFrame.from_arrays(t, self.names, out[:, :3], q, valid,
                                      frame_number=fr.frame_number, received=received)
        return frame, plan.unknown


# ---------------------------------------------------------------------------------------------
# The source


def _bind_error(port: int, ip: str, e: OSError) -> UserError:
    return UserError(f"cannot bind the NatNet data port {port} on {ip}: {e.strerror or e} (another "
                     "NatNet client on this host, e.g. libmotioncapture, may hold it; set data_port)")


class NatNetSource:
    """OptiTrack Motive (or the SITL) over NatNet 3.x/4.x, decoded in this process (no child).

    bodies: {agent_id: rigid body name}; every frame carries all of them (``valid=False`` and NaN
        for a body that is untracked, not streamed, or unknown to the model definitions).
    hostname, port_command: the server's command endpoint (Motive: its Local Interface, 1510).
    multicast: a multicast group to join (e.g. "239.255.42.99"); None = follow NAT_SERVERINFO
        (multicast if the server says so, at its advertised group), else unicast.
    data_port: the local UDP port frames arrive on; None = the port the server advertises (1511 if
        it advertises none). In unicast any port works with servers that stream to the NAT_CONNECT
        endpoint (Motive 3.x); 0 = a free one.
    interface_ip: the local address to bind (unicast) and to join the group on (multicast).
    up_axis: 'y' (Motive's default) or 'z' (the SITL's default): what the server streams.
    connect_timeout: seconds for NAT_SERVERINFO and NAT_MODELDEF, else UserError.
    frame_timeout: seconds without a frame while iterating, else UserError.
    reconnect: iteration re-connects (within connect_timeout) instead of raising on a stalled
        stream; :meth:`poll` / :meth:`maintain` re-send NAT_CONNECT every frame_timeout of silence.

    Counters: ``datagrams`` read by poll() = ``frames`` (handed out) + ``bad`` + ``stale`` +
    ``ignored``; ``bad`` (malformed or foreign datagrams, ``last_error`` says
    why), ``stale`` (frame number not newer than the last one, skipped), ``resyncs`` (the
    STALE_RESYNC-th stale frame in a row, taken: the stream went on), ``ignored`` (well-formed
    server messages other than frames), ``restarts`` (iteration re-connects), ``modeldef_requests``.
    """

    label = LABEL

    def __init__(
        self,
        bodies: Mapping[Any, str],
        *,
        hostname: str = "127.0.0.1",
        port_command: int = DEFAULT_COMMAND_PORT,
        multicast: str | None = None,
        data_port: int | None = None,
        interface_ip: str = "0.0.0.0",
        up_axis: str = axes.DEFAULT_UP_AXIS,
        connect_timeout: float = 5.0,
        frame_timeout: float = 1.0,
        reconnect: bool = False,
    ):
        self._check_bodies(bodies)
        self.bodies = {a: str(n) for a, n in bodies.items()}
        self.agent_of = {n: a for a, n in self.bodies.items()}
        #: rigid body names in the order of the frames' rows
        self.names: tuple[str, ...] = tuple(self.bodies.values())
        self.hostname = str(hostname)
        self.port_command = _port(port_command, "port_command", allow_zero=False)
        self.multicast = _multicast_group(multicast)
        self.data_port = None if data_port is None else _port(data_port, "data_port")
        self.interface_ip = _ipv4(interface_ip, "interface_ip")
        try:
            self.up_axis = axes.check_up_axis(up_axis)
        except ValueError as e:
            raise ConfigError(f"mocap up_axis: {e}") from None
        self.connect_timeout = _positive(connect_timeout, "connect_timeout")
        self.frame_timeout = _positive(frame_timeout, "frame_timeout")
        self.reconnect = bool(reconnect)
        self.host = f"{self.hostname}:{self.port_command}"
        self._decoder = BodyDecoder(self.names, self.up_axis)
        self._buf = bytearray(RECV_BUFFER)
        self._data: socket.socket | None = None
        self._cmd: socket.socket | None = None  # multicast only; unicast commands use _data
        self._server: tuple[str, int] | None = None
        self.server_info: ServerInfo | None = None
        self.version: tuple[int, int] = (0, 0)
        self.clock_frequency: int | None = None
        self.receive_port: int | None = None  # the local port the data socket is bound to
        self.group: str | None = None  # the multicast group joined, None in unicast
        self.descriptions: dict[int, RigidBodyDescription] = {}
        self.unknown_ids: set[int] = set()
        self.datagrams = self.frames = self.bad = self.stale = self.ignored = 0
        self.restarts = self.resyncs = 0
        self.modeldef_requests = 0
        self.last_error: str | None = None
        self.last_frame_number: int | None = None
        self.last_timestamp: float | None = None
        self.last_stamps: tuple[int, int, int] | None = None
        self._stale_run = 0
        self._last_keepalive = self._last_modeldef = -math.inf
        self._modeldef_pending = False
        self._connect_pending = False
        self._last_frame_t = time.monotonic()
        self._last_connect = -math.inf
        self._connect()

    @staticmethod
    def _check_bodies(bodies: Mapping[Any, str]) -> None:
        if not isinstance(bodies, Mapping) or not bodies:
            raise ConfigError("mocap bodies must map at least one agent id to a rigid body name")
        names = [str(n) for n in bodies.values()]
        if len(set(names)) != len(names):
            raise ConfigError("mocap bodies: two agents share one rigid body name")

    # -- connection ---------------------------------------------------------------------------
    def _connect(self) -> None:
        """NAT_CONNECT -> NAT_SERVERINFO, sockets, NAT_REQUEST_MODELDEF -> NAT_MODELDEF, all within
        connect_timeout; UserError otherwise (sockets closed)."""
        deadline = time.monotonic() + self.connect_timeout
        try:
            self._server = (socket.gethostbyname(self.hostname), self.port_command)
        except OSError as e:
            raise UserError(f"cannot resolve the {LABEL} host {self.hostname!r}: {e}") from None
        try:
            self._open(deadline)
            self._await_model_def(deadline)
        except BaseException:
            self._close_sockets()
            raise
        self._reset_stream_state()

    def _open(self, deadline: float) -> None:
        unicast_known = self.multicast is None and self.data_port is not None
        if unicast_known:  # connect from the data socket straight away
            first = self._data = self._bind_unicast(self.data_port)
        else:
            first = self._udp()
            try:
                first.bind((self.interface_ip, 0))
            except OSError as e:
                first.close()
                raise _bind_error(0, self.interface_ip, e) from None
        info = self._await_server_info(first, deadline)
        self._take_server_info(info)
        group = self.multicast or (info.multicast_group if info.multicast else None)
        port = self.data_port if self.data_port is not None else (info.data_port or DEFAULT_DATA_PORT)
        if group is not None:
            self._cmd, self.group = first, group
            self._data = self._bind_multicast(port, group)
            first.setblocking(False)
        elif not unicast_known:
            self._send(first, DISCONNECT_PACKET)
            first.close()
            self._data = self._bind_unicast(port)
            self._take_server_info(self._await_server_info(self._data, deadline))
        self.receive_port = self._data.getsockname()[1]
        self._data.setblocking(False)
        self._waiting = select.poll()
        self._waiting.register(self._data, select.POLLIN)

    def _udp(self) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_RCVBUF)
        except OSError:
            pass
        return s

    def _bind_unicast(self, port: int) -> socket.socket:
        """The unicast data socket (no SO_REUSEADDR: a port another client holds is an error, not
        a silent split of the stream)."""
        s = self._udp()
        try:
            s.bind((self.interface_ip, port))
        except OSError as e:
            s.close()
            raise _bind_error(port, self.interface_ip, e) from None
        return s

    def _bind_multicast(self, port: int, group: str) -> socket.socket:
        s = self._udp()
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("0.0.0.0", port))
        except OSError as e:
            s.close()
            raise _bind_error(port, "0.0.0.0", e) from None
        try:
            mreq = socket.inet_aton(group) + socket.inet_aton(self.interface_ip)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        except OSError as e:
            s.close()
            raise UserError(f"cannot join the NatNet multicast group {group} on "
                            f"{self.interface_ip}: {e.strerror or e}") from None
        return s

    def _send(self, sock: socket.socket | None, packet: bytes) -> None:
        if sock is None or self._server is None:
            return
        try:
            sock.sendto(packet, self._server)
        except OSError:
            pass  # unreachable for now: the handshake retries, the stream's timeouts report it

    def _await(self, sock: socket.socket, requests: tuple[bytes, ...], expected: int,
               deadline: float) -> int | None:
        """Send `requests` every COMMAND_RETRY s until a datagram with message id `expected`
        arrives on `sock` (into the receive buffer; returns its length) or `deadline` passes."""
        next_send = 0.0
        buf = self._buf
        while True:
            now = time.monotonic()
            if now >= deadline:
                return None
            if now >= next_send:
                for r in requests:
                    self._send(sock, r)
                next_send = now + COMMAND_RETRY
            ready, _, _ = select.select([sock], [], [], max(0.0, min(deadline, next_send) - now))
            if not ready:
                continue
            try:
                n = sock.recv_into(buf)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                continue  # e.g. ECONNREFUSED reported for an earlier datagram
            if n >= 4 and _HDR.unpack_from(buf, 0)[0] == expected:
                return n

    def _await_server_info(self, sock: socket.socket, deadline: float) -> ServerInfo:
        while True:
            n = self._await(sock, (CONNECT_PACKET,), NAT_SERVERINFO, deadline)
            if n is None:
                raise UserError(f"no {LABEL} server answered at {self.host} within "
                                f"{self.connect_timeout:g} s")
            try:
                info = parse_server_info(self._buf, n)
            except NatNetFormatError:
                self.bad += 1
                continue
            if info.version < (3, 0):
                raise UserError(f"{LABEL} server at {self.host} speaks NatNet "
                                f"{info.version[0]}.{info.version[1]}; this client decodes 3.0 "
                                "and later (Motive 2.0+: set Bitstream 3.x or 4.x in Motive)")
            return info

    def _take_server_info(self, info: ServerInfo) -> None:
        self.server_info = info
        self.version = info.version
        self.clock_frequency = info.clock_frequency

    def _await_model_def(self, deadline: float) -> None:
        sock = self._command_socket()
        self.modeldef_requests += 1
        self._last_modeldef = time.monotonic()
        while True:
            n = self._await(sock, MODELDEF_PACKETS, NAT_MODELDEF, deadline)
            if n is None:
                raise UserError(f"{LABEL} server at {self.host} answered but sent no model "
                                f"definitions within {self.connect_timeout:g} s")
            if self._take_model_def(n):
                return

    def _command_socket(self) -> socket.socket | None:
        return self._cmd if self._cmd is not None else self._data

    def _take_model_def(self, n: int) -> bool:
        try:
            descs = parse_model_def(self._buf, self.version, n)
        except NatNetFormatError as e:
            self._count_bad(e)
            return False
        self.descriptions = {d.id: d for d in descs}
        self._decoder.describe(self.descriptions)
        self.unknown_ids.clear()
        self._modeldef_pending = False
        return True

    @property
    def missing(self) -> tuple[str, ...]:
        """Configured rigid body names the server's model definitions do not describe."""
        described = {d.name for d in self.descriptions.values()}
        return tuple(n for n in self.names if n not in described)

    def _reset_stream_state(self) -> None:
        self.last_frame_number = None
        self._stale_run = 0
        now = time.monotonic()
        self._last_frame_t = self._last_connect = self._last_keepalive = now

    # -- PoseSource ---------------------------------------------------------------------------
    def fileno(self) -> int:
        """The data socket, for ``select``/``poll`` in an event loop (see :meth:`poll`)."""
        if self._data is None:
            raise UserError(f"{LABEL} source for {self.host} is closed")
        return self._data.fileno()

    def poll(self) -> list[PoseFrame]:
        """Every datagram waiting (at most MAX_DATAGRAMS_PER_POLL), without blocking, decoded into
        stacked :class:`PoseFrame` objects: ``t`` = ``time.monotonic()`` and ``received`` =
        ``time.perf_counter()`` at its ``recv``, ``frame_number`` = NatNet's. Malformed, foreign
        and stale datagrams are counted and skipped; nothing a datagram holds raises. A
        NAT_MODELDEF or NAT_SERVERINFO is taken only while this source awaits one (a refresh, a
        re-sent NAT_CONNECT), so stray ones cannot change the decoding. Also does the upkeep of
        :meth:`maintain`."""
        frames: list[PoseFrame] = []
        sock = self._data
        if sock is None:
            return frames
        recv_into, buf, waiting = sock.recv_into, self._buf, self._waiting.poll
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                n = recv_into(buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. an ICMP error surfacing on the socket: nothing to read
                self.last_error = f"recv: {e}"
                break
            received = time.perf_counter()
            t = time.monotonic()
            self.datagrams += 1
            frame = self._datagram(n, t, received)
            if frame is not None:
                frames.append(frame)
            if not waiting(0):  # (cheaper than the EAGAIN of one more recv, raised and caught)
                break
        self.maintain()
        return frames

    def _datagram(self, n: int, t: float, received: float) -> PoseFrame | None:
        """One datagram in the receive buffer: a frame, or None (counted)."""
        buf = self._buf
        if n < 4:
            self._count_bad(NatNetFormatError(f"{n}-byte datagram"))
            return None
        mid = buf[0] | buf[1] << 8
        try:
            if mid == NAT_FRAMEOFDATA:
                return self._frame(parse_frame(buf, self.version, n), t, received)
            if mid == NAT_MODELDEF and self._modeldef_pending:
                if not self._take_model_def(n):
                    return None
            elif mid == NAT_SERVERINFO and self._connect_pending:
                self._server_info_again(n)
            elif mid in SERVER_MESSAGES:
                _header(buf, n, mid)
            else:
                raise NatNetFormatError(f"message id {mid} is not a NatNet server message")
            self.ignored += 1
        except Exception as e:  # noqa: BLE001 - a datagram must never raise out of poll()
            self._count_bad(e)
        return None

    def _count_bad(self, e: Exception) -> None:
        self.bad += 1
        self.last_error = f"{type(e).__name__}: {e}"

    def _server_info_again(self, n: int) -> None:
        """The answer to a NAT_CONNECT re-sent by :meth:`maintain`: the server may have restarted
        (its frame numbers too), maybe with another NatNet version."""
        info = parse_server_info(self._buf, n)
        if info.version < (3, 0):
            raise NatNetFormatError(f"NAT_SERVERINFO of NatNet {info.version}")
        self._connect_pending = False
        self.last_frame_number = None
        if info.version != self.version:
            self._take_server_info(info)
            self._last_modeldef = -math.inf
            self._want_model_def(time.monotonic())

    def _frame(self, fr: NatNetFrame, t: float, received: float) -> PoseFrame | None:
        fn = fr.frame_number
        last = self.last_frame_number
        if last is not None and fn <= last and last - fn < RESET_GAP:
            self._stale_run += 1
            if self._stale_run < STALE_RESYNC:
                self.stale += 1
                return None
            self.resyncs += 1  # the stream went on from a bogus or restarted frame number
        self._stale_run = 0
        frame, unknown = self._decoder.pose_frame(fr, t, received)
        if unknown is not None:
            self.unknown_ids.update(unknown.tolist())
            self._want_model_def(t)
        self.last_frame_number = fn
        self.last_timestamp = fr.timestamp
        self.last_stamps = fr.stamps
        self._last_frame_t = t
        self.frames += 1
        if fr.params & 0x02:  # tracked models changed
            self._want_model_def(t)
        return frame

    # -- housekeeping -------------------------------------------------------------------------
    def _want_model_def(self, now: float) -> None:
        """Ask for the model definitions again (at most once per MODELDEF_MIN_INTERVAL)."""
        if now - self._last_modeldef < MODELDEF_MIN_INTERVAL:
            return
        self._last_modeldef = now
        self.modeldef_requests += 1
        self._modeldef_pending = True
        for p in MODELDEF_PACKETS:
            self._send(self._command_socket(), p)

    def maintain(self) -> None:
        """Non-blocking upkeep, also done by every :meth:`poll`: a NAT_KEEPALIVE each second
        (unicast), the model definitions answered on the multicast command socket, and with
        ``reconnect`` a NAT_CONNECT every frame_timeout while no frame arrives. An event loop that
        calls poll() only when :meth:`fileno` is readable should call this about once a second."""
        if self._data is None:
            return
        now = time.monotonic()
        if self._cmd is None and now - self._last_keepalive >= KEEPALIVE_INTERVAL:
            self._last_keepalive = now
            self._send(self._data, KEEPALIVE_PACKET)
        if self._cmd is not None and self._modeldef_pending:
            self._drain_command_socket()
        if self.reconnect and now - self._last_frame_t >= self.frame_timeout \
                and now - self._last_connect >= self.frame_timeout:
            self._last_connect = now
            self._connect_pending = True
            self._send(self._command_socket(), CONNECT_PACKET)

    def _drain_command_socket(self) -> None:
        sock = self._cmd
        while True:
            try:
                n = sock.recv_into(self._buf)
            except (BlockingIOError, InterruptedError, OSError):
                return
            if n >= 4 and _HDR.unpack_from(self._buf, 0)[0] == NAT_MODELDEF:
                self._take_model_def(n)

    def __iter__(self) -> Iterator[PoseFrame]:
        """Frames as they arrive (blocking). No frame for frame_timeout: UserError, or with
        ``reconnect`` a new connection (which must answer within connect_timeout)."""
        while self._data is not None:
            frames = self.poll()
            yield from frames
            if frames or self._data is None:
                continue
            silent = time.monotonic() - self._last_frame_t
            if silent >= self.frame_timeout:
                self._restart_or_raise(f"{LABEL} stream from {self.host} stopped: no frame for "
                                       f"{self.frame_timeout:g} s")
                continue
            wait = min(self.frame_timeout - silent, KEEPALIVE_INTERVAL)
            select.select([self._data], [], [], max(0.0, wait))

    def _restart_or_raise(self, problem: str) -> None:
        if not self.reconnect:
            raise UserError(problem)
        self._close_sockets()
        self._connect()
        self.restarts += 1

    def _close_sockets(self) -> None:
        data, cmd = self._data, self._cmd
        self._data = self._cmd = None
        if data is not None and cmd is None:
            self._send_final(data)
        for s in (data, cmd):
            if s is not None:
                s.close()

    def _send_final(self, sock: socket.socket) -> None:
        if self._server is not None:
            try:
                sock.sendto(DISCONNECT_PACKET, self._server)
            except OSError:
                pass

    def close(self) -> None:
        """NAT_DISCONNECT (unicast) and close the sockets."""
        self._close_sockets()

    def __enter__(self) -> "NatNetSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


# ---------------------------------------------------------------------------------------------
# Config


def _port(v: Any, key: str, allow_zero: bool = True) -> int:
    try:
        p = int(v)
    except (TypeError, ValueError):
        raise ConfigError(f"mocap {key} must be a UDP port number, not {v!r}") from None
    if isinstance(v, bool) or p != v or not (0 if allow_zero else 1) <= p <= 65535:
        raise ConfigError(f"mocap {key} must be a UDP port number, not {v!r}")
    return p


def _ipv4(v: Any, key: str) -> str:
    try:
        socket.inet_aton(str(v))
    except OSError:
        raise ConfigError(f"mocap {key} must be an IPv4 address, not {v!r}") from None
    return str(v)


def _multicast_group(v: Any) -> str | None:
    if v is None:
        return None
    g = _ipv4(v, "multicast")
    if not 224 <= socket.inet_aton(g)[0] <= 239:
        raise ConfigError(f"mocap multicast must be a multicast group (224.0.0.0/4), not {v!r}")
    return g


def _positive(v: Any, key: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ConfigError(f"mocap {key} must be a number of seconds, not {v!r}") from None
    if not x > 0 or not math.isfinite(x):
        raise ConfigError(f"mocap {key} must be > 0 s, not {v!r}")
    return x


def open_natnet_source(cfg: Mapping[str, Any]) -> NatNetSource:
    """A NatNetSource from the daemon's mocap mapping, e.g.::

        {type: natnet, hostname: 192.168.1.10, up_axis: y, bodies: {1: cf1, 2: cf2}}

    Keys: CONFIG_KEYS; an unknown key is a ConfigError naming it.
    """
    cfg = dict(cfg)
    kind = cfg.pop("type", "natnet")
    if kind != "natnet":
        raise ConfigError(f"mocap type {kind!r} is not 'natnet'")
    unknown = sorted(set(cfg) - set(CONFIG_KEYS), key=str)
    if unknown:
        raise ConfigError(f"unknown natnet mocap key(s) {', '.join(map(str, unknown))}; "
                          f"known: {', '.join(CONFIG_KEYS)}")
    bodies = cfg.pop("bodies", None)
    if not isinstance(bodies, Mapping):
        raise ConfigError("mocap: 'bodies' must map agent ids to rigid body names")
    return NatNetSource(bodies, **cfg)
