"""Live pose source: OptiTrack, Vicon, Qualisys, VRPN (and libmotioncapture's mock) through the
`motioncapture` package (Python bindings of libmotioncapture).

The client library runs in a child Python process, never in this one, because of two facts of it:

* ``motioncapture.connect()`` blocks forever, holding the GIL, when no server answers (it waits on
  a UDP receive without a timeout). In a child it can be killed: a connect timeout becomes one clear
  :class:`~swarm.errors.UserError` ("no OptiTrack server answered at HOST within N s").
* the OptiTrack client binds the data port (1511 by default) on all interfaces, so there can be one
  receiver per host; this module refuses a second live OptiTrack source in the same process.

The child writes one binary record per frame on a private pipe (the library's own chatter on stdout
is moved to stderr); the parent decodes it with ``np.frombuffer`` and one compiled loop
(:func:`_decode_rows`) into a stacked :class:`~swarm.mocap.source.PoseFrame` (read it with
``frame.arrays(names)``), so no Python loop over bodies runs in the ground station per frame. \
Frame time ``PoseFrame.t`` is the
arrival time (``time.monotonic()`` in the child right after ``waitForNextFrame()``, system-wide on
Linux) since the bindings expose no frame timestamp and no frame number.

Child protocol (all little-endian): a record is ``uint32 L``, ``uint8 type``, then ``L`` payload
bytes, written with one ``os.write``. Type ``F`` (a frame): float64 ``t`` then ``k x 7`` float64
``(x, y, z, qw, qx, qy, qz)``, one row per rigid body in the order the parent passed the names
(``LiveSource.names``), NaN for a body the system did not report; ``L = 8 + 56 k`` exactly. Type
``J``: a UTF-8 JSON object, the control messages ``{"connected": true}`` and ``{"error": "..."}``.
A record whose framing holds but whose content does not (an ``F`` of the wrong size or with a
non-finite ``t``, a ``J`` that is not a JSON object, an unknown type) is skipped and counted in
``LiveSource.skipped_records``. A length beyond any record of this source (``> max(64 KiB,
8 + 56 k)``) means the framing is lost: that is a broken client, reported as
``"<label> client for <host>: unreadable record from the client process (...)"`` (UserError, or a
restart with ``reconnect``), as a client that died.

Axes: libmotioncapture passes OptiTrack poses through as Motive streams them (no axis change, metres,
quaternion rotating body axes to world). ``up_axis`` says what the system streams (OptiTrack default
'y', Motive's default; others 'z'); the conversion to the project's Z-up world happens here, in
:func:`_to_world` (through :mod:`swarm.mocap.axes`), and nowhere else.
"""

from __future__ import annotations

import json
import math
import os
import select
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from typing import Any, Iterator, Mapping

import numba
import numpy as np

from swarm.errors import ConfigError, UserError
from swarm.mocap import axes
from swarm.mocap.source import PoseFrame

LABELS = {"optitrack": "OptiTrack", "vicon": "Vicon", "qualisys": "Qualisys", "vrpn": "VRPN",
          "mock": "mock"}

# libmotioncapture's configuration keys per type (motioncapture.cpp, MotionCapture::connect).
# Values are passed as strings. Note the library's own spelling "enable_pointclout" for Vicon.
CLIENT_KEYS = {
    "optitrack": {"hostname": "localhost", "interface_ip": "0.0.0.0", "port_command": 1510},
    "vicon": {"hostname": "localhost", "enable_objects": True, "enable_pointclout": True},
    "qualisys": {"hostname": "localhost", "port": 22222, "enable_objects": True,
                 "enable_pointcloud": True},
    "vrpn": {"hostname": "localhost"},
    "mock": {"rigid_bodies": "", "pointcloud": "", "frequency": 100},
}
# keys of this module (not passed to the client)
OWN_KEYS = {"type", "bodies", "up_axis", "connect_timeout", "frame_timeout", "reconnect"}

# Record framing of the child protocol (see the module docstring): uint32 payload length, uint8 type.
HEADER = struct.Struct("<IB")
FRAME = ord("F")
JSON = ord("J")
FLOATS_PER_BODY = 7  # x, y, z, qw, qx, qy, qz
_TIME = struct.Struct("<d")
_READ_SIZE = 1 << 20  # one os.read; a pipe holds 64 KiB unless enlarged, so one read drains it

_WORKER = r"""
import json, os, struct, sys, time
out = os.dup(1)  # the record pipe
os.dup2(2, 1)  # the C++ library prints on stdout: keep it off the record pipe
try:
    import ctypes, signal
    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG: die with the parent
except Exception:
    pass
kind, cfg, names = json.loads(sys.argv[1])
HEADER = struct.Struct("<IB")
def write(record):
    view = memoryview(record)
    try:
        while view:  # one os.write per record; the loop only finishes a partial write
            view = view[os.write(out, view):]
    except OSError:  # the parent is gone (BrokenPipeError)
        os._exit(0)
def say(obj):
    payload = json.dumps(obj).encode()
    write(HEADER.pack(len(payload), 0x4A) + payload)
try:
    import motioncapture
except ImportError as e:
    say({"error": "the motioncapture package is not installed (pip install motioncapture): %s" % e})
    sys.exit(3)
try:
    mc = motioncapture.connect(kind, cfg)
except Exception as e:
    say({"error": "%s: %s" % (type(e).__name__, e)})
    sys.exit(3)
say({"connected": True})
k = len(names)
first = {name: 7 * i for i, name in enumerate(names)}  # each body's first float in the record
blank = [float("nan")] * (7 * k)
head = HEADER.pack(8 + 56 * k, 0x46)
pack = struct.Struct("<%dd" % (1 + 7 * k)).pack
while True:
    mc.waitForNextFrame()
    t = time.monotonic()
    vals = blank.copy()
    for name, rb in mc.rigidBodies.items():
        j = first.get(name)
        if j is not None:
            x, y, z = rb.position.tolist()
            q = rb.rotation
            vals[j:j + 7] = (x, y, z, q.w, q.x, q.y, q.z)
    write(head + pack(t, *vals))
"""


class GarbledStream(ValueError):
    """The child's byte stream lost its record framing (a length no record of it can have)."""


def encode_record(kind: int, payload: bytes) -> bytes:
    """One record of the child protocol: header (payload length, type) + payload."""
    return HEADER.pack(len(payload), kind) + payload


def encode_frame(t: float, raw: np.ndarray) -> bytes:
    """The child's ``F`` record of a frame: `raw` (k, 7) rows (x, y, z, qw, qx, qy, qz), NaN rows
    for unreported bodies (what the worker script packs; for tests and tools)."""
    body = np.asarray(raw, dtype="<f8").reshape(-1, FLOATS_PER_BODY)
    return encode_record(FRAME, struct.pack("<d", t) + body.tobytes())


def encode_json(obj: Mapping[str, Any]) -> bytes:
    """The child's ``J`` record of a control message."""
    return encode_record(JSON, json.dumps(obj).encode())


class RecordReader:
    """Splits the child's byte stream into records, whatever the read boundaries.

    :meth:`feed` takes each chunk that ``os.read`` returned and gives back the records it
    completes as ``(type, payload)``; payloads are memoryviews of the chunk (no copy), except a
    record split across reads, which is assembled once in a small bytearray. A length beyond
    `max_length` loses the framing: :attr:`broken` says why, the records before it are still
    returned, and every later :meth:`feed` raises :class:`GarbledStream` (no resynchronisation:
    the stream is private to one child, so lost framing means a broken child).
    """

    def __init__(self, max_length: int):
        self.max_length = int(max_length)
        self._pending = bytearray()  # the start of a record the next chunk completes
        self.broken: str | None = None

    def feed(self, data: bytes) -> list[tuple[int, memoryview | bytes]]:
        if self.broken is not None:
            raise GarbledStream(self.broken)
        out: list[tuple[int, memoryview | bytes]] = []
        off = self._complete_pending(data, out) if self._pending else 0
        n = len(data)
        view = memoryview(data)
        unpack = HEADER.unpack_from
        while n - off >= HEADER.size and self.broken is None:
            length, kind = unpack(data, off)
            if not self._fits(length):
                break
            end = off + HEADER.size + length
            if end > n:
                break
            out.append((kind, view[off + HEADER.size:end]))
            off = end
        if off < n and self.broken is None:
            self._pending += view[off:]
        return out

    def _complete_pending(self, data: bytes, out: list) -> int:
        """Finish the record begun in earlier chunks with the start of `data`; returns how many
        bytes of `data` it took (all of them if the record is still not complete)."""
        pend = self._pending
        off = 0
        if len(pend) < HEADER.size:
            off = min(HEADER.size - len(pend), len(data))
            pend += data[:off]
            if len(pend) < HEADER.size:
                return off
        length, kind = HEADER.unpack_from(pend)
        if not self._fits(length):
            return len(data)
        take = min(HEADER.size + length - len(pend), len(data) - off)
        pend += data[off:off + take]
        off += take
        if len(pend) == HEADER.size + length:
            out.append((kind, bytes(pend[HEADER.size:])))
            pend.clear()
        return off

    def _fits(self, length: int) -> bool:
        if length <= self.max_length:
            return True
        self.broken = (f"a record of {length} bytes, more than any record of this source "
                       f"({self.max_length})")
        self._pending.clear()
        return False


def decode_frame(payload: memoryview | bytes, names: tuple[str, ...], up_axis: str,
                 received: float | None = None) -> PoseFrame | None:
    """The stacked world-frame :class:`PoseFrame` of one ``F`` payload (t, then k x 7 float64 in
    the order of `names`, a tuple); None if the payload does not fit `names` or its time is not
    finite. Rows are converted by :func:`_decode_rows` (the conversion of :func:`_to_world`)."""
    k = len(names)
    if len(payload) != 8 + 8 * FLOATS_PER_BODY * k:
        return None
    (t,) = _TIME.unpack_from(payload)
    if not math.isfinite(t):
        return None
    body = np.frombuffer(payload, dtype="<f8", count=FLOATS_PER_BODY * k, offset=8)
    p_map, q_map = _MAPS[up_axis]
    pos, quat, ok = _decode_rows(body.reshape(k, FLOATS_PER_BODY), p_map, q_map)
    return PoseFrame._of_stack(t, names, pos, quat, ok, received=received)


@numba.njit(cache=True)
def _decode_rows(body, p_map, q_map):  # pragma: no cover - compiled
    """Rows (x, y, z, qw, qx, qy, qz) of a record -> world positions (k, 3), unit quaternions
    (k, 4) with w >= 0, valid (k,): ``pos = p @ p_map``, ``quat = q @ q_map / |q|`` as
    :func:`_to_world` computes them (the axis change is orthogonal: normalising after it is the
    same). A row is valid when its seven numbers are finite and its quaternion is not zero;
    invalid rows are NaN. One compiled loop: the numpy version was ~17 small calls per frame,
    several microseconds each when the frame wakes a cold CPU."""
    k = body.shape[0]
    pos = np.empty((k, 3))
    quat = np.empty((k, 4))
    ok = np.empty(k, dtype=np.bool_)
    for i in range(k):
        finite = True
        for j in range(7):
            finite = finite and math.isfinite(body[i, j])
        n2 = 0.0
        for j in range(4):
            v = 0.0
            for m in range(4):
                v += body[i, 3 + m] * q_map[m, j]
            quat[i, j] = v
            n2 += v * v
        good = finite and n2 > 0.0 and math.isfinite(n2)
        ok[i] = good
        if good:
            scale = 1.0 / math.sqrt(n2)
            if quat[i, 0] < 0.0:
                scale = -scale
            for j in range(4):
                quat[i, j] *= scale
            for j in range(3):
                v = 0.0
                for m in range(3):
                    v += body[i, m] * p_map[m, j]
                pos[i, j] = v
        else:
            for j in range(3):
                pos[i, j] = np.nan
            for j in range(4):
                quat[i, j] = np.nan
    return pos, quat, ok


def warm_up() -> None:
    """Compile (or load from numba's cache) the decoder, so the first frame does not pay it."""
    names = ("a", "b")
    raw = np.array([[1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0], [np.nan] * FLOATS_PER_BODY])
    payload = encode_frame(0.0, raw)[HEADER.size:]
    for up in axes.UP_AXES:
        decode_frame(memoryview(payload), names, up)


_MAPS = {up: axes.linear_maps(up) for up in axes.UP_AXES}


def _to_world(pos: np.ndarray, quat: np.ndarray, up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    """The one axis conversion of live poses into the Z-up world (via :mod:`swarm.mocap.axes`), for
    one pose or stacks (k, 3) / (k, 4) of unit quaternions: Y-up (x, y, z) -> (x, -z, y),
    q -> q_c q q_c* with q_c the +90 deg rotation about x; quaternions returned with w >= 0.
    Evaluated as two small matrix products (:func:`swarm.mocap.axes.linear_maps`); new arrays either way
    (:func:`_decode_rows` computes the same for a whole record in one compiled loop)."""
    p_map, q_map = _MAPS[up_axis]
    pos = np.asarray(pos, dtype=float) @ p_map
    quat = np.asarray(quat, dtype=float) @ q_map
    quat = np.where(quat[..., :1] < 0, -quat, quat)
    return pos, quat


class LiveSource:
    """A :class:`~swarm.mocap.source.PoseSource` over a live motion-capture system.

    kind: 'optitrack' | 'vicon' | 'qualisys' | 'vrpn' | 'mock'.
    bodies: {agent_id: rigid body name}; frames carry every one of them (keyed by rigid body name,
        ``valid=False`` and NaN when the system did not report it in that frame).
    config: libmotioncapture keys of that type (see CLIENT_KEYS), e.g. {'hostname': '10.0.0.2'}.
    up_axis: 'y' or 'z', the up axis the system streams. Default: 'y' for OptiTrack (Motive's
        default streaming axes, :data:`swarm.mocap.axes.DEFAULT_UP_AXIS`), 'z' for the others
        (Vicon, Qualisys are Z-up). The SITL NatNet server streams Z-up unless told otherwise.
    connect_timeout: seconds to wait for the server before raising UserError.
    frame_timeout: seconds without a frame (after connecting) before raising UserError.
    reconnect: when the stream stalls or the client process dies (a malformed packet can hang or
        crash libmotioncapture), restart the client once per incident instead of raising; the
        restart must connect within connect_timeout. `restarts` counts them.
    """

    _optitrack_open = 0
    _guard = threading.Lock()

    def __init__(
        self,
        kind: str,
        bodies: Mapping[Any, str],
        config: Mapping[str, Any] | None = None,
        *,
        up_axis: str | None = None,
        connect_timeout: float = 5.0,
        frame_timeout: float = 1.0,
        reconnect: bool = False,
        stderr: Any = subprocess.DEVNULL,
    ):
        if kind not in CLIENT_KEYS:
            raise ConfigError(f"unknown mocap type {kind!r}; use one of {', '.join(CLIENT_KEYS)}")
        config = dict(config or {})
        unknown = set(config) - set(CLIENT_KEYS[kind])
        if unknown:
            raise ConfigError(f"unknown {kind} mocap key(s) {', '.join(sorted(unknown))}; "
                              f"known: {', '.join(CLIENT_KEYS[kind])}")
        if up_axis is None:
            up_axis = axes.DEFAULT_UP_AXIS if kind == "optitrack" else "z"
        try:
            up_axis = axes.check_up_axis(up_axis)
        except ValueError as e:
            raise ConfigError(f"mocap up_axis: {e}") from None
        if not bodies:
            raise ConfigError("mocap bodies must map at least one agent id to a rigid body name")
        names = list(bodies.values())
        if len(set(names)) != len(names):
            raise ConfigError("mocap bodies: two agents share one rigid body name")
        self.kind = kind
        self.label = LABELS[kind]
        self.bodies = {a: str(n) for a, n in bodies.items()}
        self.agent_of = {n: a for a, n in self.bodies.items()}
        self.up_axis = up_axis
        self.connect_timeout = float(connect_timeout)
        self.frame_timeout = float(frame_timeout)
        self.host = str(config.get("hostname", CLIENT_KEYS[kind].get("hostname", "")))
        self.client_config = {k: _as_cfg_str(v) for k, v in config.items()}
        self.reconnect = bool(reconnect)
        self.restarts = 0
        self._stderr = stderr
        #: rigid body names in the order of the frames' rows (and of the child's records)
        self.names: tuple[str, ...] = tuple(self.bodies.values())
        #: records skipped because their framing held but their content did not (see module doc)
        self.skipped_records = 0
        self._max_record = max(1 << 16, 8 + 8 * FLOATS_PER_BODY * len(self.names))
        self._reader = RecordReader(self._max_record)
        self._ready: deque[PoseFrame | dict] = deque()  # decoded, not yet handed out
        self._eof = False
        self._proc: subprocess.Popen | None = None
        self._counted = False
        if kind == "optitrack":
            with LiveSource._guard:
                if LiveSource._optitrack_open:
                    raise UserError("a live OptiTrack source is already open in this process: the "
                                    "client binds the data port on all interfaces, one per host")
                LiveSource._optitrack_open += 1
                self._counted = True
        try:
            self._start()
        except BaseException:
            self.close()
            raise

    # -- child process ------------------------------------------------------------------------
    def _start(self) -> None:
        arg = json.dumps([self.kind, self.client_config, list(self.names)])
        self._reader = RecordReader(self._max_record)
        self._ready.clear()
        self._eof = False
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _WORKER, arg],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._stderr, close_fds=True,
        )
        os.set_blocking(self._proc.stdout.fileno(), False)  # poll() reads until the pipe is empty
        try:
            warm_up()  # while the child imports and connects
            msg = self._read_message(self.connect_timeout)
            if msg is None:
                code = self._exit_code()
                if code is None:
                    raise UserError(f"no {self.label} server answered at {self.host} within "
                                    f"{self.connect_timeout:g} s")
                raise UserError(f"{self.label} client at {self.host} exited (code {code}) "
                                "before connecting")
            if isinstance(msg, dict) and "error" in msg:
                raise UserError(f"{self.label} connection to {self.host} failed: {msg['error']}")
        except BaseException:
            self._kill()
            raise

    def _read_chunk(self) -> int:
        """One ``os.read`` of the record pipe; what it completes is decoded into ``_ready``, every
        frame stamped ``received`` = ``time.perf_counter()`` right after that read. Returns the
        bytes read: 0 at end of file (``_eof`` set), -1 when nothing was waiting. Raises
        :class:`GarbledStream` when the framing is lost (now or earlier)."""
        if self._reader.broken is not None:
            raise GarbledStream(self._reader.broken)
        try:
            chunk = os.read(self._proc.stdout.fileno(), _READ_SIZE)
        except BlockingIOError:
            return -1
        received = time.perf_counter()
        if not chunk:
            self._eof = True
            return 0
        for kind, payload in self._reader.feed(chunk):
            item = self._decode(kind, payload, received)
            if item is None:
                self.skipped_records += 1
            else:
                self._ready.append(item)
        if self._reader.broken is not None:  # after queueing the good records before it
            raise GarbledStream(self._reader.broken)
        return len(chunk)

    def _decode(self, kind: int, payload: memoryview | bytes,
                received: float) -> PoseFrame | dict | None:
        """A frame, a control message (dict), or None for a record to skip."""
        if kind == FRAME:
            return decode_frame(payload, self.names, self.up_axis, received)
        if kind == JSON:
            try:
                msg = json.loads(bytes(payload))
            except ValueError:
                return None
            return msg if isinstance(msg, dict) else None
        return None

    def _read_message(self, timeout: float) -> PoseFrame | dict | None:
        """Next frame or control message from the child within `timeout` s; None on timeout or
        child exit. Lost framing comes back as an ``{"error": ...}`` message."""
        deadline = time.monotonic() + timeout
        fd = self._proc.stdout.fileno()
        while not self._ready:
            if self._reader.broken is not None:  # after the records that came before it
                return {"error": _unreadable(GarbledStream(self._reader.broken))}
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                return None
            try:
                if self._read_chunk() == 0:
                    return None
            except GarbledStream:
                pass  # reported once the records before it are handed out
        return self._ready.popleft()

    # -- PoseSource ---------------------------------------------------------------------------
    def _exit_code(self) -> int | None:
        """The child's exit code; after EOF on its pipe, wait a moment for it to be reaped."""
        if self._eof:
            try:
                return self._proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
        return self._proc.poll()

    def __iter__(self) -> Iterator[PoseFrame]:
        while self._proc is not None:
            msg = self._read_message(self.frame_timeout)
            if isinstance(msg, PoseFrame):
                yield msg
                continue
            if self._proc is None:  # closed meanwhile
                return
            if msg is not None and "error" in msg:
                problem = f"{self.label} client for {self.host}: {msg['error']}"
            elif msg is not None:  # another control message ("connected" again): not a frame
                continue
            elif (code := self._exit_code()) is not None:
                problem = f"{self.label} client for {self.host} died (code {code})"
            else:
                problem = (f"{self.label} stream from {self.host} stopped: no frame for "
                           f"{self.frame_timeout:g} s")
            self._restart_or_raise(problem)

    def _restart_or_raise(self, problem: str) -> None:
        """UserError(problem), or with ``reconnect`` a fresh client (which must connect)."""
        if not self.reconnect:
            raise UserError(problem)
        self._kill()
        self._start()  # raises UserError when the server does not answer again
        self.restarts += 1

    def fileno(self) -> int:
        """The child's frame pipe, for ``select`` in an event loop (see :meth:`poll`)."""
        if self._proc is None:
            raise UserError(f"{self.label} source is closed")
        return self._proc.stdout.fileno()

    def poll(self) -> list[PoseFrame]:
        """Every frame that has arrived, without blocking (for an event loop that selects on
        :meth:`fileno`). A dead client raises UserError (or restarts, with ``reconnect``).

        Frames are stacked (:meth:`PoseFrame.arrays`; ``bodies`` is built only if read), each
        stamped ``received`` at the read that completed it."""
        frames: list[PoseFrame] = []
        if self._proc is None:
            return frames
        garbled = None
        try:
            while self._read_chunk() == _READ_SIZE:  # a full read: more may be waiting
                pass
        except GarbledStream as e:
            garbled = e
        ready = self._ready
        while ready:
            item = ready.popleft()
            if isinstance(item, PoseFrame):
                frames.append(item)
            elif "error" in item:
                raise UserError(f"{self.label} client for {self.host}: {item['error']}")
        if garbled is not None:  # the frames before the garbage are good: hand them out
            self._restart_or_raise(f"{self.label} client for {self.host}: {_unreadable(garbled)}")
        elif self._eof:
            self._restart_or_raise(f"{self.label} client for {self.host} died "
                                   f"(code {self._exit_code()})")
        return frames

    def _kill(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            if proc.poll() is None:
                proc.kill()  # the child may sit in a C++ receive holding its GIL: no SIGTERM dance
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                pass
            if proc.stdout is not None:
                proc.stdout.close()

    def close(self) -> None:
        self._kill()
        if self._counted:
            with LiveSource._guard:
                LiveSource._optitrack_open -= 1
            self._counted = False

    def __enter__(self) -> "LiveSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def _unreadable(e: GarbledStream) -> str:
    return f"unreadable record from the client process ({e})"


def _as_cfg_str(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def open_live_source(cfg: Mapping[str, Any]) -> LiveSource:
    """Build a LiveSource from a deployment mapping, e.g.::

        {type: optitrack, hostname: 192.168.1.10, up_axis: y, bodies: {1: cf1, 2: cf2}}
    """
    cfg = dict(cfg)
    kind = cfg.pop("type", None)
    if kind is None:
        raise ConfigError("mocap: missing 'type' (optitrack, vicon, qualisys, vrpn or mock)")
    bodies = cfg.pop("bodies", None)
    if not isinstance(bodies, Mapping):
        raise ConfigError("mocap: 'bodies' must map agent ids to rigid body names")
    own = {k: cfg.pop(k) for k in sorted(OWN_KEYS - {"type", "bodies"}) if k in cfg}
    return LiveSource(str(kind), bodies, cfg, **own)
