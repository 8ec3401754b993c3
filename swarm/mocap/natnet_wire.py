"""The NatNet 3.x/4.x wire format: message ids and constants, the client's command packets, and
bounded parsers from a datagram's bytes to numpy arrays and dataclasses (no sockets, no clock).

:func:`parse_server_info`, :func:`parse_model_def` and :func:`parse_frame` decode NAT_SERVERINFO,
NAT_MODELDEF and NAT_FRAMEOFDATA; :class:`BodyDecoder` turns a frame's rigid-body records into
stacked world-frame :class:`~swarm.mocap.source.PoseFrame` rows. The source that receives the
datagrams is :class:`swarm.mocap.natnet_client.NatNetSource`.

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
datagram raises :class:`NatNetFormatError`.

Axes (:class:`BodyDecoder`): ``up_axis`` says what the server streams ('y' is Motive's default,
the SITL streams 'z'); poses are converted into the Z-up metre world by the linear maps of
:mod:`swarm.mocap.axes` (built once from its functions), quaternions [w, x, y, z] with w >= 0.
Positions are the streamed ones: unlike libmotioncapture, the model definition's
rigid-body offset is not added (the SDK sample does not add it either; the SITL sends zeros).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Mapping, NamedTuple

import numpy as np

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

QUAT_NORM_TOLERANCE = 1e-2  # a "tracked" quaternion further than this from unit norm is invalid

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
        group = "%d.%d.%d.%d" % tuple(bytes(data[279:283]))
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


def axis_maps(up_axis: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(P (3, 3), Q (4, 4)) with ``world position = p @ P`` and ``world quaternion = q @ Q``
    ([w, x, y, z]) for a source streaming `up_axis` up; None for 'z' (no change). Rows are the
    images of the basis vectors under :func:`axes.position_to_world` / :func:`axes.quat_to_world`."""
    if axes.check_up_axis(up_axis) == "z":
        return None
    return axes.linear_maps(up_axis)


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
