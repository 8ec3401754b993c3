"""OptiTrack Motive (or the SITL's server) over NatNet 3.x/4.x, received and decoded in this process.

:class:`NatNetSource` is a second OptiTrack source beside :class:`swarm.mocap.live.LiveSource`
(libmotioncapture in a child process). It reads NAT_FRAMEOFDATA datagrams straight from its UDP
socket in the caller's event loop (:meth:`NatNetSource.fileno` / :meth:`NatNetSource.poll`), so a
frame's ``received`` stamp is the datagram's receipt by this process (no pipe hop), and it carries
what libmotioncapture's bindings hide: the server's frame number (``PoseFrame.frame_number``) and
timestamp (:attr:`NatNetSource.last_timestamp`, :attr:`NatNetSource.last_stamps`).

The wire format (packet layouts, the parsers, :class:`BodyDecoder`) is in
:mod:`swarm.mocap.natnet_wire`; its names are re-exported here. A malformed, truncated or foreign
datagram is counted in ``NatNetSource.bad`` (never raised) by the source. Only datagrams from the
server's address (the IP ``hostname`` resolves to; any port: Motive streams from its data socket) are
decoded at all: the rest are counted in ``foreign`` (and ``bad``) and dropped unread, so a stray
sender on the lab network can neither feed poses nor cost a frame. On the server's address the
stream is locked to the endpoint (address and port) of the first valid frame: datagrams from the
server's command port (its replies) and that endpoint are decoded, others are ``foreign`` unless the
stream has been silent for RELOCK_S and theirs is a valid frame (a restarted server's new socket). A
malformed datagram from the server itself costs only itself: each datagram is decoded on its own,
nothing of it is kept.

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
Motive's default, the SITL streams 'z'); poses come out in the Z-up metre world (see
:mod:`swarm.mocap.natnet_wire`).
"""

from __future__ import annotations

import math
import select
import socket
import time
from typing import Any, Iterator, Mapping

from swarm.errors import ConfigError, UserError
from swarm.mocap import axes
from swarm.mocap.natnet_wire import (
    CONNECT_PACKET, DATASET_CAMERA, DATASET_DEVICE, DATASET_FORCEPLATE, DATASET_MARKERSET,
    DATASET_RIGIDBODY, DATASET_SKELETON, DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT,
    DISCONNECT_PACKET, KEEPALIVE_PACKET, LABELED_MARKER_SIZE, MODELDEF_MASK, MODELDEF_PACKETS,
    NAT_CONNECT, NAT_DISCONNECT, NAT_FRAMEOFDATA, NAT_KEEPALIVE, NAT_MESSAGESTRING, NAT_MODELDEF,
    NAT_REQUEST, NAT_REQUEST_FRAMEOFDATA, NAT_REQUEST_MODELDEF, NAT_RESPONSE, NAT_SERVERINFO,
    NAT_UNRECOGNIZED_REQUEST, QUAT_NORM_TOLERANCE, RB_RECORD_SIZE, SERVER_MESSAGES, BodyDecoder,
    NatNetFormatError, NatNetFrame, RigidBodyDescription, ServerInfo, _header, _HDR, axis_maps,
    command_packet, parse_frame, parse_model_def, parse_server_info, record_maps,
    rigid_body_dtype,
)
from swarm.mocap.source import PoseFrame

__all__ = [
    # the source (this module)
    "NatNetSource", "open_natnet_source", "CONFIG_KEYS", "LABEL", "KEEPALIVE_INTERVAL",
    "MODELDEF_MIN_INTERVAL", "COMMAND_RETRY", "RESET_GAP", "STALE_RESYNC",
    "MAX_DATAGRAMS_PER_POLL", "RELOCK_S", "RECV_BUFFER", "SOCKET_RCVBUF",
    # the wire format (swarm.mocap.natnet_wire), re-exported
    "NAT_CONNECT", "NAT_SERVERINFO", "NAT_REQUEST", "NAT_RESPONSE", "NAT_REQUEST_MODELDEF",
    "NAT_MODELDEF", "NAT_REQUEST_FRAMEOFDATA", "NAT_FRAMEOFDATA", "NAT_MESSAGESTRING",
    "NAT_DISCONNECT", "NAT_KEEPALIVE", "NAT_UNRECOGNIZED_REQUEST", "SERVER_MESSAGES",
    "DATASET_MARKERSET", "DATASET_RIGIDBODY", "DATASET_SKELETON", "DATASET_FORCEPLATE",
    "DATASET_DEVICE", "DATASET_CAMERA", "DEFAULT_COMMAND_PORT", "DEFAULT_DATA_PORT",
    "RB_RECORD_SIZE", "LABELED_MARKER_SIZE", "MODELDEF_MASK", "QUAT_NORM_TOLERANCE",
    "NatNetFormatError", "command_packet", "CONNECT_PACKET", "KEEPALIVE_PACKET",
    "DISCONNECT_PACKET", "MODELDEF_PACKETS", "ServerInfo", "RigidBodyDescription", "NatNetFrame",
    "parse_server_info", "parse_model_def", "parse_frame", "rigid_body_dtype", "axis_maps",
    "record_maps", "BodyDecoder",
]

KEEPALIVE_INTERVAL = 1.0  # s between NAT_KEEPALIVEs (unicast)
MODELDEF_MIN_INTERVAL = 1.0  # s between model-definition refreshes
COMMAND_RETRY = 0.25  # s between repeated handshake requests (UDP may drop one)
RELOCK_S = 0.5  # s of silence from the stream's endpoint before another port of the server may take it
RESET_GAP = 1000  # a frame number this far behind the newest is a server restart, not a stale frame
STALE_RESYNC = 3  # this many stale frames in a row: the newest seen was bogus, follow the stream
MAX_DATAGRAMS_PER_POLL = 1024  # bound one poll() under a flood; the socket stays readable
RECV_BUFFER = 65536  # > the largest UDP datagram over IPv4 (65507 bytes)
SOCKET_RCVBUF = 4 << 20  # bytes asked of the kernel (capped by net.core.rmem_max)

LABEL = "OptiTrack"
#: keys of the daemon's ``mocap`` section for ``type: natnet``
CONFIG_KEYS = ("type", "bodies", "hostname", "port_command", "multicast", "data_port",
               "interface_ip", "up_axis", "connect_timeout", "frame_timeout", "reconnect")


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
    ``ignored``; ``bad`` (malformed or foreign datagrams, ``last_error`` says why; ``foreign``: those
    of them not from the server's stream or command endpoint, dropped unread), ``stale`` (frame number
    not newer than the last one, skipped), ``resyncs`` (the STALE_RESYNC-th stale frame in a row,
    taken: the stream went on), ``ignored`` (well-formed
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
        self.restarts = self.resyncs = self.foreign = 0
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
                n, addr = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                continue  # e.g. ECONNREFUSED reported for an earlier datagram
            if addr[0] != self._server[0]:
                self.foreign += 1
                continue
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
        self._stream_from = None  # the endpoint frames come from (locked on the first valid one)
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
        recv_into, buf, waiting = sock.recvfrom_into, self._buf, self._waiting.poll
        server_ip, command = self._server[0], self._server
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                n, addr = recv_into(buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. an ICMP error surfacing on the socket: nothing to read
                self.last_error = f"recv: {e}"
                break
            received = time.perf_counter()
            t = time.monotonic()
            self.datagrams += 1
            frame = None
            if addr == self._stream_from or addr == command:
                frame = self._datagram(n, t, received)
            elif addr[0] == server_ip and (self._stream_from is None or t - self._last_frame_t >= RELOCK_S) \
                    and n >= 4 and (buf[0] | buf[1] << 8) == NAT_FRAMEOFDATA:
                frame = self._datagram(n, t, received)
                if frame is not None:
                    self._stream_from = addr
            else:
                self.foreign += 1
                self._count_bad(NatNetFormatError(f"datagram from {addr[0]}:{addr[1]}, not the server's stream"))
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
                n, addr = sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError, OSError):
                return
            if addr[0] != self._server[0]:
                self.foreign += 1
                continue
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
