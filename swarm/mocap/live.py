"""Live pose source: OptiTrack, Vicon, Qualisys, VRPN (and libmotioncapture's mock) through the
`motioncapture` package (Python bindings of libmotioncapture).

The client library runs in a child Python process, never in this one, because of two facts of it:

* ``motioncapture.connect()`` blocks forever, holding the GIL, when no server answers (it waits on
  a UDP receive without a timeout). In a child it can be killed: a connect timeout becomes one clear
  :class:`~swarm.errors.UserError` ("no OptiTrack server answered at HOST within N s").
* the OptiTrack client binds the data port (1511 by default) on all interfaces, so there can be one
  receiver per host; this module refuses a second live OptiTrack source in the same process.

The child prints one JSON line per frame on a private pipe (the library's own chatter on stdout is
moved to stderr). Frame time ``PoseFrame.t`` is the arrival time (``time.monotonic()``, system-wide
on Linux) since the bindings expose no frame timestamp and no frame number.

Axes: libmotioncapture passes OptiTrack poses through as Motive streams them (no axis change, metres,
quaternion rotating body axes to world). ``up_axis`` says what the system streams (OptiTrack default
'y', Motive's default; others 'z'); the conversion to the project's Z-up world happens here, in
:func:`_to_world` (through :mod:`swarm.mocap.axes`), and nowhere else.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
from typing import Any, Iterator, Mapping

import numpy as np

from swarm.errors import ConfigError, UserError
from swarm.mocap import axes
from swarm.mocap.source import BodyPose, PoseFrame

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

_WORKER = r"""
import json, os, sys, time
proto = os.fdopen(os.dup(1), "w", buffering=1)
os.dup2(2, 1)  # the C++ library prints on stdout: keep it off the frame pipe
try:
    import ctypes, signal
    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG: die with the parent
except Exception:
    pass
kind, cfg = json.loads(sys.argv[1])
def say(obj):
    try:
        proto.write(json.dumps(obj) + "\n")
    except (BrokenPipeError, OSError):
        os._exit(0)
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
while True:
    mc.waitForNextFrame()
    t = time.monotonic()
    bodies = {}
    for name, rb in mc.rigidBodies.items():
        p = rb.position
        q = rb.rotation
        bodies[name] = [float(p[0]), float(p[1]), float(p[2]), q.w, q.x, q.y, q.z]
    say({"t": t, "b": bodies})
"""

def _to_world(pos: np.ndarray, quat: np.ndarray, up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    """The one axis conversion of live poses into the Z-up world (via :mod:`swarm.mocap.axes`), for
    one pose or stacks (k, 3) / (k, 4) of unit quaternions: Y-up (x, y, z) -> (x, -z, y),
    q -> q_c q q_c* with q_c the +90 deg rotation about x; quaternions returned with w >= 0."""
    quat = axes.quat_to_world(quat, up_axis)
    pos = axes.position_to_world(pos, up_axis, "m")
    quat = np.where(quat[..., :1] < 0, -quat, quat)
    return pos, quat


_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)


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
        self._buf = b""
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
        arg = json.dumps([self.kind, self.client_config])
        self._buf, self._eof = b"", False
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _WORKER, arg],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._stderr, close_fds=True,
        )
        try:
            msg = self._read_message(self.connect_timeout)
            if msg is None:
                code = self._exit_code()
                if code is None:
                    raise UserError(f"no {self.label} server answered at {self.host} within "
                                    f"{self.connect_timeout:g} s")
                raise UserError(f"{self.label} client at {self.host} exited (code {code}) "
                                "before connecting")
            if "error" in msg:
                raise UserError(f"{self.label} connection to {self.host} failed: {msg['error']}")
        except BaseException:
            self._kill()
            raise

    def _read_message(self, timeout: float) -> dict | None:
        """Next JSON line from the child within `timeout` s; None on timeout or child exit."""
        deadline = time.monotonic() + timeout
        fd = self._proc.stdout.fileno()
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                return None
            chunk = os.read(fd, 65536)
            if not chunk:
                self._eof = True
                return None
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        try:
            return json.loads(line)
        except ValueError:
            return {"error": f"unreadable line from the client process: {line[:80]!r}"}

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
            if msg is not None and "t" in msg:
                yield self._frame(msg)
                continue
            if self._proc is None:  # closed meanwhile
                return
            if msg is not None and "error" in msg:
                problem = f"{self.label} client for {self.host}: {msg['error']}"
            elif (code := self._exit_code()) is not None:
                problem = f"{self.label} client for {self.host} died (code {code})"
            else:
                problem = (f"{self.label} stream from {self.host} stopped: no frame for "
                           f"{self.frame_timeout:g} s")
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
        :meth:`fileno`). A dead client raises UserError (or restarts, with ``reconnect``)."""
        frames: list[PoseFrame] = []
        if self._proc is None:
            return frames
        received = time.perf_counter()
        fd = self._proc.stdout.fileno()
        while True:
            ready, _, _ = select.select([fd], [], [], 0.0)
            if not ready:
                break
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                self._eof = True
                break
            received = time.perf_counter()
            self._buf += chunk
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if "t" in msg:
                frames.append(self._frame(msg, received))
            elif "error" in msg:
                raise UserError(f"{self.label} client for {self.host}: {msg['error']}")
        if self._eof:
            code = self._exit_code()
            if not self.reconnect:
                raise UserError(f"{self.label} client for {self.host} died (code {code})")
            self._kill()
            self._start()
            self.restarts += 1
        return frames

    def _frame(self, msg: dict, received: float | None = None) -> PoseFrame:
        """All bodies of one frame converted at once (stacked arrays: this runs at 120-360 Hz)."""
        got = msg.get("b", {})
        names = list(self.bodies.values())
        raw = np.full((len(names), 7), np.nan)
        for k, name in enumerate(names):
            v = got.get(name)
            if v is not None and len(v) == 7:
                raw[k] = v
        ok = np.isfinite(raw).all(axis=1)
        norm = np.linalg.norm(raw[:, 3:], axis=1)
        ok &= norm > 0
        pos, quat = _to_world(raw[:, :3], raw[:, 3:] / np.where(ok, norm, 1.0)[:, None], self.up_axis)
        out: dict[str, BodyPose] = {}
        for k, name in enumerate(names):
            if ok[k]:
                out[name] = BodyPose(name, pos[k], quat[k], valid=True)
            else:
                out[name] = BodyPose(name, _NAN3.copy(), _NAN4.copy(), valid=False)
        return PoseFrame(t=float(msg["t"]), bodies=out, frame_number=None, received=received)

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
