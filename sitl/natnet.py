"""A NatNet server that streams simulated rigid-body poses as OptiTrack Motive would.

Protocol: NatNet 4.1 by default (Motive 3.x), NatNet 3.1 (Motive 2.x) as an option; the packet
layouts are in docs/natnet.md. A client sends NAT_CONNECT to the command port (1510), gets a
NAT_SERVERINFO answer (with the data port and whether the stream is multicast), asks for the model
definitions (NAT_REQUEST_MODELDEF -> NAT_MODELDEF: rigid-body names and ids), and then receives
NAT_FRAMEOFDATA packets: unicast to the client's IP on the data port (1511) by default, or to the
multicast group 239.255.42.99 when `multicast=True`.

Poses come from a callback ``get_poses() -> (t, pos (n,3), quat (n,4) [w,x,y,z], valid (n,))`` in
the simulator's world frame (Z-up, metres). The server adds the measurement faults a lab sees:
position/orientation noise (seeded), latency, dropped frames and occlusions over time windows, and
streams Z-up (default) or Y-up (Motive's default; (x, y, z)_zup -> (x, z, -y)_yup).

This module must never import `swarm`: the SITL talks to the ground station only through sockets.
Malformed bytes on the command port are counted and dropped; they never stop the server.
The packet layouts (builders, decoders, axes) are in `sitl.natnet_wire`; their names are
re-exported here.
"""

from __future__ import annotations

import argparse
import math
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

from .natnet_wire import (  # noqa: F401 - the wire format's names, re-exported
    _HEADER,
    APP_VERSION,
    CLOCK_FREQUENCY,
    DATASET_RIGIDBODY,
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
    MAX_RATE_HZ,
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_DISCONNECTBYTIMEOUT,
    NAT_DISCOVERY,
    NAT_ECHOREQUEST,
    NAT_ECHORESPONSE,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_MESSAGESTRING,
    NAT_MODELDEF,
    NAT_REQUEST,
    NAT_REQUEST_FRAMEOFDATA,
    NAT_REQUEST_MODELDEF,
    NAT_RESPONSE,
    NAT_SERVERINFO,
    NAT_UNRECOGNIZED_REQUEST,
    Q_ZUP_TO_YUP,
    RB_SIZE,
    SERVER_NAME,
    SUPPORTED_VERSIONS,
    _packet,
    _qmul,
    _version_tuple,
    decode_frame,
    decode_model_def,
    decode_server_info,
    frame_packet,
    model_def_packet,
    server_info_packet,
    zup_to_yup,
)

# ---------------------------------------------------------------------------------------------
# Server


def _small_rotations(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """n quaternions of random rotation vectors with per-axis standard deviation `sigma` rad."""
    v = rng.normal(0.0, sigma, size=(n, 3))
    angle = np.linalg.norm(v, axis=1)
    axis = np.where(angle[:, None] > 0, v / np.maximum(angle, 1e-300)[:, None], 0.0)
    return np.concatenate([np.cos(angle / 2)[:, None], np.sin(angle / 2)[:, None] * axis], axis=1)


# ---------------------------------------------------------------------------------------------
# Server


@dataclass(frozen=True)
class Occlusion:
    name: str
    t0: float
    t1: float


PoseCallback = Callable[[], tuple]


class NatNetServer:
    """Stream rigid bodies over NatNet; start() spawns the command and streaming threads.

    bodies: [(streaming id, rigid body name)] in the order `get_poses` returns them.
    get_poses: () -> (t, pos (n,3), quat (n,4) [w,x,y,z], valid (n,)) in world Z-up metres; `t`
        (seconds) is the frame timestamp; None takes `clock()`. `valid` False = not trackable.
    rate_hz: frames per second, (0, 360]. The streaming thread paces on the wall (monotonic) clock.
    command_port: 0 binds a free port (read `.command_port` after start()).
    data_port: where unicast clients receive (they bind it; advertised in NAT_SERVERINFO).
    up_axis: 'z' (project world) or 'y' (Motive's default).
    noise_pos / noise_rot: standard deviation per axis, metres / radians (rotation-vector noise).
    latency: seconds between a frame's mid-exposure time and its transmission.
    drop_prob: probability that a frame is not transmitted (the frame number still advances).
    occlusions: [(name, t0, t1)]: the body is untracked for t0 <= t < t1 (frame time).
    occlusion_mode: 'flag' (Motive: body stays in the frame, tracking-valid bit cleared, pose
        zero) or 'omit' (body left out of the frame).
    multicast: stream to `multicast_group` instead of unicasting to connected clients.
    unicast_to: where a connected client's frames go: 'data_port' (its IP at `data_port`, what
        libmotioncapture expects), 'source' (the address and port its NAT_CONNECT came from, what
        Motive 3.x does and the NatNet SDK's NatNetClient.py expects) or 'both'.
    client_timeout: seconds without NAT_CONNECT/NAT_KEEPALIVE after which a unicast client is
        dropped (Motive does this); None (default) keeps clients until NAT_DISCONNECT, since
        libmotioncapture sends no keep-alives.
    clock: seconds, used for frame time when get_poses gives t=None; default monotonic since start.
    """

    def __init__(
        self,
        bodies: Iterable[tuple[int, str]],
        get_poses: PoseCallback,
        rate_hz: float = 120.0,
        command_port: int = DEFAULT_COMMAND_PORT,
        data_port: int = DEFAULT_DATA_PORT,
        host: str = "127.0.0.1",
        up_axis: str = "z",
        noise_pos: float = 0.0,
        noise_rot: float = 0.0,
        latency: float = 0.0,
        drop_prob: float = 0.0,
        occlusions: Iterable[tuple[str, float, float]] = (),
        occlusion_mode: str = "flag",
        seed: int = 0,
        clock: Callable[[], float] | None = None,
        multicast: bool = False,
        multicast_group: str = DEFAULT_MULTICAST_GROUP,
        multicast_ttl: int = 1,
        unicast_to: str = "data_port",
        client_timeout: float | None = None,
        natnet_version: tuple[int, int] | str = (4, 1),
    ):
        self.bodies = [(int(i), str(n)) for i, n in bodies]
        ids = [i for i, _ in self.bodies]
        names = [n for _, n in self.bodies]
        if len(set(ids)) != len(ids) or len(set(names)) != len(names):
            raise ValueError("rigid body ids and names must be unique")
        if not 0 < rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}], got {rate_hz}")
        if up_axis not in ("z", "y"):
            raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")
        if occlusion_mode not in ("flag", "omit"):
            raise ValueError(f"occlusion_mode must be 'flag' or 'omit', got {occlusion_mode!r}")
        if unicast_to not in ("data_port", "source", "both"):
            raise ValueError(f"unicast_to must be 'data_port', 'source' or 'both', got {unicast_to!r}")
        if not 0.0 <= drop_prob <= 1.0:
            raise ValueError("drop_prob must be in [0, 1]")
        if latency < 0 or noise_pos < 0 or noise_rot < 0:
            raise ValueError("latency and noise must be >= 0")
        self.occlusions = [Occlusion(str(n), float(a), float(b)) for n, a, b in occlusions]
        for o in self.occlusions:
            if o.name not in names:
                raise ValueError(f"occlusion of unknown rigid body {o.name!r}")
        self.get_poses = get_poses
        self.rate_hz = float(rate_hz)
        self.command_port = int(command_port)
        self.data_port = int(data_port)
        self.host = host
        self.up_axis = up_axis
        self.noise_pos = float(noise_pos)
        self.noise_rot = float(noise_rot)
        self.latency = float(latency)
        self.drop_prob = float(drop_prob)
        self.occlusion_mode = occlusion_mode
        self.multicast = bool(multicast)
        self.multicast_group = multicast_group
        self.multicast_ttl = int(multicast_ttl)
        self.unicast_to = unicast_to
        self.client_timeout = None if client_timeout is None else float(client_timeout)
        self.version = _version_tuple(natnet_version)
        self._rng = np.random.default_rng(seed)
        self._clock = clock
        self._t_start = 0.0
        self._index = {n: k for k, (_, n) in enumerate(self.bodies)}
        # unicast target -> (source address of its NAT_CONNECT, last contact, via command socket)
        self._clients: dict[tuple[str, int], tuple[tuple[str, int], float, bool]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._cmd_sock: socket.socket | None = None
        self._data_sock: socket.socket | None = None
        self._last_frame: bytes | None = None
        self.frame_number = 0
        self.stats = dict(frames=0, sent=0, dropped=0, bad_packets=0, requests=0, pose_errors=0)

    # -- lifecycle --------------------------------------------------------------------------
    def start(self, stream: bool = True) -> "NatNetServer":
        """Bind the sockets and answer clients; with ``stream=False`` no frames are sent on the wall
        clock: the owner calls :meth:`build_frame` and :meth:`send` on its own (simulated) clock."""
        if self._threads:
            raise RuntimeError("server already started")
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cmd.bind((self.host, self.command_port))
        self.command_port = cmd.getsockname()[1]
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.multicast:
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.multicast_ttl)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.host))
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        data.bind((self.host, 0))
        self._cmd_sock, self._data_sock = cmd, data
        self._stop.clear()
        self._t_start = time.monotonic()
        self._threads = [threading.Thread(target=self._command_loop, name="natnet-command", daemon=True)]
        if stream:
            self._threads.append(threading.Thread(target=self._stream_loop, name="natnet-stream", daemon=True))
        for th in self._threads:
            th.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads = []
        for s in (self._cmd_sock, self._data_sock):
            if s is not None:
                s.close()
        self._cmd_sock = self._data_sock = None

    def __enter__(self) -> "NatNetServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def clients(self) -> list[tuple[str, int]]:
        with self._lock:
            return list(self._clients)

    def now(self) -> float:
        return self._clock() if self._clock is not None else time.monotonic() - self._t_start

    # -- command port -----------------------------------------------------------------------
    def _command_loop(self) -> None:
        sock = self._cmd_sock
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([sock], [], [], 0.05)
                if not ready:
                    continue
                data, addr = sock.recvfrom(65535)
            except OSError:
                if self._stop.is_set():
                    return
                continue  # e.g. ECONNREFUSED from an earlier reply's ICMP: keep serving
            try:
                reply = self.handle_command(data, addr)
            except Exception:  # noqa: BLE001 - malformed input must never stop the server
                self.stats["bad_packets"] += 1
                reply = None
            if reply is not None:
                try:
                    sock.sendto(reply, addr)
                except OSError:
                    pass

    def handle_command(self, data: bytes, addr: tuple[str, int]) -> bytes | None:
        """Answer one command-port packet; None = no reply. Public for tests."""
        if len(data) < 4:
            self.stats["bad_packets"] += 1
            return None
        mid, nbytes = _HEADER.unpack_from(data)
        payload = data[4 : 4 + nbytes]
        if nbytes > len(data) - 4:
            self.stats["bad_packets"] += 1
            return None
        self.stats["requests"] += 1
        if mid == NAT_CONNECT:
            if not self.multicast:
                now = time.monotonic()
                with self._lock:
                    if self.unicast_to in ("data_port", "both"):
                        self._clients[(addr[0], self.data_port)] = (addr, now, False)
                    if self.unicast_to in ("source", "both"):
                        self._clients[addr] = (addr, now, True)
            return server_info_packet(self.version, self.data_port, self.multicast,
                                      self.multicast_group)
        if mid == NAT_REQUEST_MODELDEF:
            return model_def_packet(self.bodies, self.version)
        if mid == NAT_REQUEST_FRAMEOFDATA:
            return self._last_frame
        if mid in (NAT_KEEPALIVE, NAT_DISCONNECT):
            with self._lock:
                for key, (src, _, via_cmd) in list(self._clients.items()):
                    if src == addr or (src[0] == addr[0] and not via_cmd):
                        if mid == NAT_DISCONNECT:
                            del self._clients[key]
                        else:
                            self._clients[key] = (src, time.monotonic(), via_cmd)
            return None
        if mid == NAT_ECHOREQUEST:
            ticks = int(time.monotonic() * CLOCK_FREQUENCY)
            return _packet(NAT_ECHORESPONSE, payload[:8].ljust(8, b"\0") + struct.pack("<Q", ticks))
        if mid == NAT_REQUEST:
            text = payload.split(b"\0", 1)[0].decode("utf-8", "replace")
            if text.startswith("Bitstream"):
                return _packet(NAT_RESPONSE, f"Bitstream,{self.version[0]}.{self.version[1]}\0".encode())
            return _packet(NAT_RESPONSE, struct.pack("<i", 0))
        return _packet(NAT_UNRECOGNIZED_REQUEST, b"")

    # -- streaming --------------------------------------------------------------------------
    def build_frame(self) -> tuple[bytes | None, float]:
        """Sample get_poses, apply faults; returns (packet or None if dropped, frame time)."""
        t, pos, quat, valid = self.get_poses()
        t = self.now() if t is None else float(t)
        n = len(self.bodies)
        pos = np.array(pos, dtype=float).reshape(n, 3)
        quat = np.array(quat, dtype=float).reshape(n, 4)
        quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        tracked = np.array(valid, dtype=bool).reshape(n) & np.all(np.isfinite(pos), axis=1)
        tracked &= np.all(np.isfinite(quat), axis=1)
        for o in self.occlusions:
            if o.t0 <= t < o.t1:
                tracked[self._index[o.name]] = False
        if self.noise_pos > 0:
            pos = pos + self._rng.normal(0.0, self.noise_pos, size=pos.shape)
        if self.noise_rot > 0:
            quat = _qmul(_small_rotations(self._rng, n, self.noise_rot), quat)
        if self.up_axis == "y":
            pos, quat = zup_to_yup(pos, quat)
        quat = np.where(quat[:, :1] < 0, -quat, quat)
        pos = np.where(tracked[:, None], pos, 0.0)
        quat = np.where(tracked[:, None], quat, np.array([1.0, 0.0, 0.0, 0.0]))
        keep = np.arange(n) if self.occlusion_mode == "flag" else np.flatnonzero(tracked)
        self.frame_number += 1
        self.stats["frames"] += 1
        mid = max(0, int(round(t * CLOCK_FREQUENCY)))
        stamps = (mid, mid, mid + int(round(self.latency * CLOCK_FREQUENCY)))
        pkt = frame_packet(
            self.frame_number,
            [self.bodies[k][0] for k in keep],
            pos[keep],
            quat[keep][:, [1, 2, 3, 0]],
            tracked[keep],
            t,
            self.version,
            stamps=stamps,
        )
        self._last_frame = pkt
        if self.drop_prob > 0 and self._rng.random() < self.drop_prob:
            self.stats["dropped"] += 1
            return None, t
        return pkt, t

    def _targets(self) -> list[tuple[tuple[str, int], bool]]:
        if self.multicast:
            return [((self.multicast_group, self.data_port), False)]
        with self._lock:
            if self.client_timeout is not None:
                old = time.monotonic() - self.client_timeout
                for key in [k for k, (_, seen, _) in self._clients.items() if seen < old]:
                    del self._clients[key]
            return [(key, via_cmd) for key, (_, _, via_cmd) in self._clients.items()]

    def send(self, pkt: bytes) -> None:
        """Transmit one frame packet to every client (or the multicast group)."""
        self._send(pkt)

    def _send(self, pkt: bytes) -> None:
        for addr, via_cmd in self._targets():
            sock = self._cmd_sock if via_cmd else self._data_sock
            try:
                sock.sendto(pkt, addr)
                self.stats["sent"] += 1
            except (OSError, AttributeError):
                pass  # unreachable client (or stopping): keep streaming to the others

    def _stream_loop(self) -> None:
        period = 1.0 / self.rate_hz
        next_tick = time.monotonic()
        pending: list[tuple[float, bytes]] = []  # (send time, packet), latency queue
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_tick:
                try:
                    pkt, _ = self.build_frame()
                except Exception:  # noqa: BLE001 - a bad pose callback must not kill the stream
                    self.stats["pose_errors"] += 1
                    pkt = None
                if pkt is not None:
                    pending.append((next_tick + self.latency, pkt))
                next_tick += period
                if now - next_tick > 10 * period:  # fell far behind (suspended): resynchronise
                    next_tick = now + period
            while pending and pending[0][0] <= time.monotonic():
                self._send(pending.pop(0)[1])
            wake = min([next_tick] + [p[0] for p in pending[:1]])
            delay = wake - time.monotonic()
            if delay > 0:
                self._stop.wait(min(delay, 0.05))


# ---------------------------------------------------------------------------------------------
# CLI: python -m sitl.natnet --bodies cf1,cf2


def circle_poses(names: Sequence[str], radius: float = 1.0, height: float = 1.0,
                 period: float = 10.0, clock: Callable[[], float] = time.monotonic):
    """A get_poses callback: bodies evenly spaced on a circle, flying round it facing forward."""
    n = len(names)
    t0 = clock()

    def get_poses():
        t = clock() - t0
        phase = 2 * np.pi * (t / period + np.arange(n) / max(n, 1))
        pos = np.stack([radius * np.cos(phase), radius * np.sin(phase), np.full(n, height)], 1)
        yaw = phase + np.pi / 2
        quat = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
        return t, pos, quat, np.ones(n, dtype=bool)

    return get_poses


def _parse_occlusion(text: str) -> tuple[str, float, float]:
    try:
        name, t0, t1 = text.split(":")
        return name, float(t0), float(t1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"occlusion must be NAME:T0:T1, got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.natnet",
                                description="Stream rigid bodies on circles over NatNet (Motive-like).")
    p.add_argument("--bodies", default="cf1", help="comma-separated rigid body names (ids 1..n)")
    p.add_argument("--rate", type=float, default=120.0, help="frames per second (<= 360)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on")
    p.add_argument("--command-port", type=int, default=DEFAULT_COMMAND_PORT)
    p.add_argument("--data-port", type=int, default=DEFAULT_DATA_PORT)
    p.add_argument("--up-axis", choices=("z", "y"), default="z")
    p.add_argument("--natnet", default="4.1", choices=("4.1", "3.1"), help="protocol version")
    p.add_argument("--multicast", action="store_true", help="stream to --group instead of unicast")
    p.add_argument("--group", default=DEFAULT_MULTICAST_GROUP)
    p.add_argument("--unicast-to", choices=("data_port", "source", "both"), default="data_port",
                   help="unicast target: client IP at the data port (libmotioncapture), the "
                        "NAT_CONNECT source address (Motive 3.x, NatNetClient.py) or both")
    p.add_argument("--client-timeout", type=float, default=None,
                   help="drop unicast clients silent for this many seconds (default: never)")
    p.add_argument("--noise-pos", type=float, default=0.0, help="metres (std per axis)")
    p.add_argument("--noise-rot", type=float, default=0.0, help="radians (std per axis)")
    p.add_argument("--latency", type=float, default=0.0, help="seconds")
    p.add_argument("--drop", type=float, default=0.0, help="probability a frame is dropped")
    p.add_argument("--occlude", type=_parse_occlusion, action="append", default=[],
                   metavar="NAME:T0:T1", help="occlude a body over [T0, T1) s (repeatable)")
    p.add_argument("--radius", type=float, default=1.0)
    p.add_argument("--duration", type=float, default=0.0, help="seconds; 0 = until Ctrl-C")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    names = [n for n in a.bodies.split(",") if n]
    try:
        server = NatNetServer(
            list(enumerate(names, start=1)), circle_poses(names, radius=a.radius), rate_hz=a.rate,
            command_port=a.command_port, data_port=a.data_port, host=a.host, up_axis=a.up_axis,
            noise_pos=a.noise_pos, noise_rot=a.noise_rot, latency=a.latency, drop_prob=a.drop,
            occlusions=a.occlude, seed=a.seed, multicast=a.multicast, multicast_group=a.group,
            unicast_to=a.unicast_to, client_timeout=a.client_timeout,
            natnet_version=a.natnet,
        )
        server.start()
    except (ValueError, OSError) as e:
        print(f"natnet: {e}", flush=True)
        return 2
    print(f"NatNet {a.natnet} server on {a.host}: command port {server.command_port}, data port "
          f"{a.data_port} ({'multicast ' + a.group if a.multicast else 'unicast'}), "
          f"{len(names)} bodies at {a.rate:g} Hz, {a.up_axis.upper()}-up", flush=True)
    try:
        end = time.monotonic() + a.duration if a.duration > 0 else math.inf
        last = 0.0
        while time.monotonic() < end:
            time.sleep(0.2)
            if time.monotonic() - last > 5.0:
                last = time.monotonic()
                print(f"frames {server.stats['frames']} sent {server.stats['sent']} "
                      f"clients {server.clients}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
