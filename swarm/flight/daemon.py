"""`FlightDaemon`: fly the FTISS formation on MAVLink vehicles from live mocap (docs/daemon.md).

Phases: connect -> pre-flight checks -> GUIDED, arm, take off -> verified hover -> fix each
vehicle's local NED frame (Q_i) -> fly to the start positions -> formation (the law on every mocap
frame) -> land all, wait for touchdown and disarm -> report.  Any failure path lands (or stops)
the vehicles: failsafes raise `Abort`, which `run()` turns into landing everything; an unexpected
exception lands everything before it propagates.  One thread, one event loop (`_pump`): mocap
frames, MAVLink messages, the 1 Hz GCS heartbeat, the >= 10 Hz setpoint keep-alive, mocap relay,
failsafe checks and the status display.  The data path per frame is
mocap frame -> FormationController (bearings -> law) -> setpoints -> links.
"""
from __future__ import annotations

import math
import os
import select
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarm.vehicles.mavlink import ned
from swarm.flight.clock import SimClock, WallClock
from swarm.config.scenario import Scenario
from swarm.core.controller import FormationController
from swarm.errors import GeometryFault, UserError
from swarm.config.flight import FlightConfig, Limits, RelayMocap
from swarm.core.formation import f_of_positions
from swarm.sim.kinematic import settling_time
from swarm.vehicles.mavlink.link import MASK_VELOCITY_YAW, MODE_NAMES, VehicleLink, mavlink
from swarm.vehicles.mavlink.mavpack import SetpointSender
from swarm.flight.setpoints import clip_world, formation_setpoints, track
from swarm.flight.setpoints import warm_up as setpoints_warm_up
from swarm.mocap.health import MocapHealth
from swarm.flight.recorder import RunRecorder
from swarm.flight.safety import brake_mask, closest_pair, fence_breaches, heading_disagreement_deg


#: telemetry rates the daemon asks each vehicle for (Hz; 0 = off). It reads attitude (heading check),
#: local position (the brake's hold), landed state, battery; GPS, global position and VFR_HUD it never
#: reads: at 100 vehicles they were a third of the ~3,700 messages per second it had to parse.
TELEMETRY_HZ = ((mavlink.MAVLINK_MSG_ID_ATTITUDE, 10.0), (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0),
                (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0), (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
                (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 0.0), (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0.0),
                (mavlink.MAVLINK_MSG_ID_VFR_HUD, 0.0))


class Abort(Exception):
    """A failsafe or a refusal during flight: land all (except ``exclude``), optionally braking first."""

    def __init__(self, reason: str, exclude: tuple[int, ...] = (), brake: bool = False, estop: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.exclude = exclude
        self.brake = brake
        self.estop = estop


@dataclass
class Vehicle:
    """The daemon's view of one agent's vehicle."""

    k: int
    agent: str
    link: VehicleLink
    body: str
    leader: bool
    expected_heading: float = 0.0  # rad
    h: float | None = None  # measured heading offset (rad), fixed before the formation phase
    yaw_hold: float = 0.0  # NED yaw sent with every setpoint
    origin: np.ndarray | None = None  # world position of the vehicle's LOCAL_NED origin
    M: np.ndarray = field(default_factory=lambda: np.eye(3))
    braking: bool = False
    hold_ned: np.ndarray | None = None  # braking on the vehicle's own position estimate (its mocap is lost)
    hold_world: np.ndarray | None = None  # braking on mocap (world target), while its own pose is fresh
    last_sp: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_speed: float = 0.0
    heading_warned: float = -1e9
    relay_M: np.ndarray | None = None  # world -> NED fixed at pre-flight, with ``origin`` (relay_mocap)
    relay_h: float = 0.0


class FlightDaemon:
    def __init__(self, scenario: Scenario, out: Path, *, dry_run: bool = False, signing_key: bytes | None = None,
                 status: bool = True, mocap_source=None, duration: float | None = None):
        self.s = scenario
        self.f = scenario.formation
        sec = scenario.sections
        if "vehicles" not in sec:
            raise UserError(f"{scenario.path}: a deployment needs a vehicles section")
        if "mocap" not in sec:
            raise UserError(f"{scenario.path}: a deployment needs a mocap section")
        self.vehicles_cfg = sec["vehicles"]
        self.mocap_cfg = sec["mocap"]
        self.fc: FlightConfig = sec.get("flight") or FlightConfig()
        if duration is not None:
            self.fc = replace(self.fc, duration=duration)
        self.lim: Limits = sec.get("limits") or Limits()
        self.relay: RelayMocap = sec.get("relay_mocap") or RelayMocap()
        self.dry_run = dry_run
        self.signing_key = signing_key
        self.show_status = status
        self.out = Path(out)
        self.clock = SimClock() if self.fc.clock == "sim" else WallClock()
        if (Path(out) / "events.jsonl").exists():
            raise UserError(f"{out} already holds a run; choose another --out (nothing is overwritten)")
        self.rec = RunRecorder(self.out, self.f.ids, list(self.f.followers),
                               [self.f.edge_label(k) for k in range(self.f.m)])
        self.rec.write_config(scenario.raw)
        self.phase = "init"
        self.failsafes: list[dict[str, Any]] = []
        self.interrupts = 0
        self._interrupt_name = "Ctrl-C"
        self.landing = False
        self._src = mocap_source
        self.vehicles: list[Vehicle] = []
        n = self.f.n
        self.pos = np.full((n, 3), np.nan)
        self.quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.seen = np.full(n, -math.inf)  # run time of each body's last valid pose
        self.vel = np.zeros((n, 3))
        self._vref_t = np.full(n, -math.inf)
        self._vref_p = np.zeros((n, 3))
        self._body_names = tuple(self.mocap_cfg.bodies[a] for a in self.f.ids)
        self._sees = self.f.observers_matrix()  # [i, j]: follower i senses agent j
        self.health = MocapHealth([str(a) for a in self.f.ids], max_speed=self.mocap_cfg.max_speed)
        self.frames = 0
        self._pending_mocap: list[tuple] = []
        self._pending_law: tuple | None = None
        self.skipped_frames = 0  # frames only recorded: a newer one was already waiting (the law runs on the newest)
        self._timers: dict[str, float] = {}
        self._poller = None  # _poll_set
        self._poll_n = -1
        self._src_fd: int | None = None
        self.controller: FormationController | None = None
        self.latencies: list[float] = []  # ms from the frame's receipt in this process to the last setpoint sent
        self.latencies_udp: list[float] = []  # ms from the mocap client's UDP receipt (adds the client-process hop)
        self.cpu: list[float] = []
        self.err_t: list[float] = []
        self.err_norm: list[float] = []
        self._last_status = 0.0
        self._law_t_prev: float | None = None
        self._formation_t0: float | None = None
        self._plan: dict[int, np.ndarray] = {}
        self._integ = np.zeros((n, 3))
        self._last_frame_wall = None
        self.u_last = np.zeros((len(self.f.followers), 3))
        self.summary: dict[str, Any] = {}
        self._estop_reason: str | None = None  # set by the second Ctrl-C
        self._brake_t: float | None = None  # last hold update of the brake before landing
        self._boot_t: dict[str, float] = {}  # run time of each vehicle's boot (from SYSTEM_TIME.time_boot_ms)

    # ================================================================== entry point
    def run(self) -> dict[str, Any]:
        old = signal.getsignal(signal.SIGINT)
        old_term = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGINT, self._on_sigint)
        signal.signal(signal.SIGTERM, self._on_sigterm)  # `kill`, systemd stop: land all, as a first Ctrl-C
        self.status = "ok"
        try:
            try:
                self._run_phases()
            except KeyboardInterrupt:
                if self._estop_reason is not None:  # second Ctrl-C: confirm the stop outside the signal handler
                    self.status = f"emergency stop ({self._estop_reason})"
                    self._estop_all(self._estop_reason)
                raise
        finally:
            signal.signal(signal.SIGINT, old)
            signal.signal(signal.SIGTERM, old_term)
            self._finish(self.status)
            if self.fc.realtime_priority > 0:  # back to normal (a caller may go on in this process)
                try:
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
                except (AttributeError, OSError):
                    pass
        return self.summary

    def _realtime(self) -> None:
        """flight.realtime_priority: the loop under SCHED_FIFO, so the SITL, a desktop or the mocap client
        cannot hold a frame back (the tail of the latency on a shared machine). Not permitted: a warning."""
        prio = self.fc.realtime_priority
        if prio <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (AttributeError, PermissionError, OSError) as e:
            self._event("warning", f"flight.realtime_priority {prio}: not permitted ({e}); flying at normal "
                                   "priority (needs CAP_SYS_NICE or root)")
            return
        self._event("realtime", f"SCHED_FIFO priority {prio}")

    def _run_phases(self) -> None:
        try:
            self._realtime()
            self._connect()
            self._preflight()
            if self.dry_run:
                self._dry_run_formation()
            else:
                self._takeoff()
                self._hover()
                self._fix_frames()
                self._goto_start()
                self._formation()
                self._land_all("end of run")
        except Abort as a:
            self.status = f"aborted: {a.reason}"
            self.failsafes.append({"t": self.now() if self.clock.ready else None, "phase": self.phase,
                                   "reason": a.reason})
            self._event("failsafe", a.reason)
            if a.estop:
                self._estop_all(a.reason)
            else:
                self._land_all(a.reason, exclude=a.exclude, brake=a.brake)
        except UserError as e:
            self.status = f"refused: {e}"
            self._event("refused", str(e))
            self._land_all(str(e))
            raise
        except BaseException as e:  # a bug, or KeyboardInterrupt outside the pump: land first
            if isinstance(e, KeyboardInterrupt) and self._estop_reason is not None:
                raise  # the second Ctrl-C: stop the motors, do not land (run() confirms the stop)
            self.status = f"error: {type(e).__name__}: {e}"
            self._event("exception", "".join(traceback.format_exception_only(type(e), e)).strip())
            self._land_all(f"exception {type(e).__name__}")
            raise

    # ================================================================== I/O loop
    def _on_sigint(self, signum, frame) -> None:
        """First Ctrl-C: land all (the event loop raises Abort).  Second: emergency motor stop now (one
        force-disarm + flight termination to every vehicle from here, confirmed by run())."""
        self.interrupts += 1
        if self.interrupts >= 2 and self._estop_reason is None:
            self._estop_reason = "second Ctrl-C"
            for v in self.vehicles:
                v.link.disarm(force=True)
                v.link.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1)
            raise KeyboardInterrupt

    def _on_sigterm(self, signum, frame) -> None:
        """SIGTERM: land all (the event loop raises Abort); it never escalates to a motor stop."""
        if self.interrupts == 0:
            self.interrupts = 1
            self._interrupt_name = "SIGTERM"

    def now(self) -> float:
        return self.clock.now()

    def _event(self, kind: str, text: str = "", **extra) -> None:
        e = self.rec.event(self.now() if self.clock.ready else None, kind, text, **extra)
        if self.show_status and kind not in ("ack", "param"):
            print(f"[{e['t'] if e['t'] is not None else '-':>9}] {kind}: {text}", flush=True)

    def _due(self, name: str, period: float) -> bool:
        """True once per ``period`` wall seconds; the schedule keeps its phase (no drift from the loop's
        lateness) unless it fell more than a period behind."""
        t = time.monotonic()
        nxt = self._timers.get(name)
        if nxt is None or t >= nxt:
            self._timers[name] = nxt + period if nxt is not None and t - nxt < period else t + period
            return True
        return False

    def _pump(self, timeout: float = 0.0) -> None:
        """Handle every input for about ``timeout`` wall seconds (at least one pass). Mocap comes first:
        it is taken before the links of a pass and again between links whenever a frame is waiting, so
        a burst of telemetry never holds a frame back."""
        deadline = time.monotonic() + timeout
        poller, by_fd = self._poll_set()
        src_fd = self._src_fd
        while True:
            left = deadline - time.monotonic()
            try:
                events = poller.poll(max(0.0, min(left, 0.01)) * 1e3)
            except InterruptedError:
                events = []
            if src_fd is not None and self._mocap_waiting():
                self._take_mocap()
            wall = time.monotonic()
            if self._due("poll_all", 0.2):  # links without a descriptor (serial, tcp) and anything buffered
                links = [v.link for v in self.vehicles]
            else:  # only the sockets that have data: 100 idle recv attempts cost a millisecond
                links = [by_fd[fd] for fd, _ in events if fd in by_fd]
            for link in links:
                link.poll(wall)
                if src_fd is not None and self._mocap_waiting():
                    self._take_mocap()
                    wall = time.monotonic()
            self._periodic()
            self.rec.tlog.flush()
            if self.interrupts == 1 and not self.landing:
                raise Abort(f"{self._interrupt_name}: land all")
            if time.monotonic() >= deadline:
                return

    def _poll_set(self) -> tuple[Any, dict[int, VehicleLink]]:
        """The poll object over every link's descriptor and the mocap pipe (rebuilt once a second: a
        reconnecting tcp or serial link may change its descriptor)."""
        src_fd = self._src.fileno() if self._src is not None else None
        if self._poller is None or src_fd != self._src_fd or self._poll_n != len(self.vehicles) \
                or self._due("poll_set", 1.0):
            self._poll_n = len(self.vehicles)
            by_fd = {fd: v.link for v in self.vehicles if (fd := v.link.fileno()) is not None}
            poller = select.poll()
            for fd in by_fd:
                poller.register(fd, select.POLLIN)
            self._src_fd = src_fd
            self._src_poller = select.poll()
            if self._src_fd is not None:
                poller.register(self._src_fd, select.POLLIN)
                self._src_poller.register(self._src_fd, select.POLLIN)
            self._poller, self._by_fd = poller, by_fd
        return self._poller, self._by_fd

    def _mocap_waiting(self) -> bool:
        return bool(self._src_poller.poll(0))

    def _take_mocap(self) -> None:
        """Every frame waiting: all are recorded, the law runs on the newest; records after the sends."""
        c0 = time.thread_time()
        frames = self._src.poll()
        for k, fr in enumerate(frames):
            self._on_frame(fr, latest=k == len(frames) - 1)
        law_ran = self._pending_law is not None
        self._flush_records()  # after the setpoints are out
        if law_ran:
            self.cpu.append(time.thread_time() - c0)

    def _on_message(self, link: VehicleLink, msg) -> None:
        kind = msg.get_type()
        if kind == "SYSTEM_TIME":
            wall = time.monotonic()
            self.clock.sample(msg.time_unix_usec * 1e-6, wall)
            # the vehicle's boot in the run clock (aligns its own logs, time_boot_ms, with the run): exact with
            # the SITL's clock (run t = SYSTEM_TIME's time - the first one), within the link delay on hardware
            if self.clock.kind == "sim":
                self._boot_t[link.name] = msg.time_unix_usec * 1e-6 - self.clock.sim0 - msg.time_boot_ms * 1e-3
            elif self.clock.ready:
                self._boot_t[link.name] = self.clock.at(wall) - msg.time_boot_ms * 1e-3
        elif kind == "COMMAND_ACK":
            self.rec.event(None, "ack", vehicle=link.name, command=int(msg.command), result=int(msg.result))
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
            self._event("statustext", f"{link.name}: {text.rstrip(chr(0))}")
        elif kind == "HEARTBEAT" and msg.get_srcSystem() == link.sysid:
            prev = getattr(link, "_last_mode", None)
            mode = (int(msg.custom_mode), bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
            if prev is not None and prev != mode:
                self._event("vehicle", f"{link.name}: mode {MODE_NAMES.get(mode[0], mode[0])}, "
                                       f"{'armed' if mode[1] else 'disarmed'}")
            link._last_mode = mode

    def _on_frame(self, fr, latest: bool = True) -> None:
        """One mocap frame: update the poses; in the formation phase run the law and send setpoints
        first; the velocity estimate and the records afterwards (the latency is to the last setpoint)."""
        t_arrival = fr.received or time.perf_counter()
        t = self.clock.at(fr.t) if self.clock.ready else 0.0
        pos, quat, valid = fr.arrays(self._body_names)  # stacked, in agent order (a cached index)
        ok = self.health.check(t, pos, quat, valid) if self.clock.ready else valid
        self.pos[ok], self.quat[ok], self.seen[ok] = pos[ok], quat[ok], t
        self.frames += 1
        self._last_frame_wall = time.monotonic()
        if not latest:
            self.skipped_frames += 1
        elif self.phase == "formation":
            self._formation_step(t, t_arrival, fr.t)
        elif self.phase == "goto_start":
            self._goto_step(t)
        elif self.phase == "land" and self._brake_t is not None:  # the brake before landing
            for v in self.vehicles:
                if v.braking:
                    self._send_hold(v, min(max(t - self._brake_t, 0.0), 0.1))
            self._brake_t = t
        span = t - self._vref_t  # velocity over >= 50 ms, so frame-time jitter does not make spikes
        upd = ok & (span >= 0.05)
        good = upd & (span < 0.5)
        self.vel[good] = (pos[good] - self._vref_p[good]) / span[good, None]
        self._vref_t[upd], self._vref_p[upd] = t, pos[upd]
        self._pending_mocap.append((t, fr.t, pos, quat, valid))

    def _flush_records(self) -> None:
        """Write what the last batch of frames produced (mocap rows in order, then the law's rows)."""
        for row in self._pending_mocap:
            self.rec.mocap(*row)
        self._pending_mocap.clear()
        if self._pending_law is not None:
            t, dt, pos, freeze, u, w_hat, sp, braking, latency = self._pending_law
            self._pending_law = None
            f = self.f
            self.rec.law_row(t, dt, pos, freeze, u)
            err = f_of_positions(pos, f.edges, f.rho) - f.f_star
            self.err_t.append(t)
            self.err_norm.append(float(np.linalg.norm(err)))
            self.rec.timeseries_row(t, pos, err, w_hat, u, sp, braking, latency)
        self.rec.tlog.flush()

    def _periodic(self) -> None:
        maintain = getattr(self._src, "maintain", None)  # NatNetSource: keep-alive, re-contact a silent server
        if maintain is not None and self._due("mocap_maintain", 1.0):
            maintain()
        # the GCS heartbeat: 1 Hz of the run clock (5 Hz of wall time until the SITL's clock is known)
        if self._due("heartbeat", min(1.0, self.clock.wall_interval(1.0)) if self.clock.settled else 0.2):
            for v in self.vehicles:
                v.link.heartbeat()
        if not self.clock.ready:
            return
        now = self.now()
        if self.phase in ("formation", "goto_start", "dry_run"):
            period = self.clock.wall_interval(1.0 / self.fc.setpoint_rate)
            if self._last_frame_wall is None or time.monotonic() - self._last_frame_wall > period:
                if self._due("keepalive", period):
                    self._resend()
        if self.relay.enabled and not self.dry_run and self._due("relay", self.clock.wall_interval(1.0 / self.relay.rate)):
            self._relay_mocap()
        if self.show_status and self._due("status", 0.5):
            self._print_status(now)
        if self.phase in ("takeoff", "hover", "fix_frames", "goto_start", "formation", "dry_run"):
            self._check_failsafes(now)

    # ================================================================== phases
    def _warm_up(self) -> None:
        """Compile the law before any link is open: a compile pause later would starve the heartbeats."""
        warm = self._make_controller(np.tile([1.0, 0.0, 0.0, 0.0], (self.f.n, 1)))
        p = np.zeros((self.f.n, 3))
        shape = np.asarray(self.s.simulation.initial if self.s.simulation is not None else self.f.desired_shape, float)
        p[:, : shape.shape[1]] = shape
        p = p + np.linspace(0.0, 0.01, self.f.n)[:, None]
        try:
            warm.step(p, 0.01)
            warm.step(p, 0.01)
        except GeometryFault:
            pass
        SetpointSender([])  # compiles (or loads from numba's cache) the packer's kernels
        setpoints_warm_up()

    def _connect(self) -> None:
        self.phase = "connect"
        self._warm_up()
        if self._src is None:
            m = self.mocap_cfg
            cfg = dict(m.options)
            cfg.update(type=m.type, bodies=dict(m.bodies))
            if m.up_axis:
                cfg["up_axis"] = m.up_axis
            cfg.setdefault("connect_timeout", 10.0)
            cfg.setdefault("reconnect", True)
            if m.type == "natnet":  # in this process: a frame's arrival is its datagram's
                from swarm.mocap.natnet_client import open_natnet_source

                self._src = open_natnet_source(cfg)
            else:  # libmotioncapture in a child process
                from swarm.mocap.live import open_live_source

                self._src = open_live_source(cfg)
        expected = {}
        for k, a in enumerate(self.f.ids):
            vc = self.vehicles_cfg[a]
            link = VehicleLink(a, vc.mavlink, vc.sysid, vc.compid, gcs_sysid=self.fc.gcs_sysid, baud=vc.baud,
                               signing_key=self.signing_key, tlog=self.rec.tlog, on_message=self._on_message)
            self.vehicles.append(Vehicle(k, a, link, vc.rigid_body, k in set(self.f.leaders),
                                         expected_heading=math.radians(getattr(vc, "heading_offset_deg", 0.0))))
            expected[a] = vc.mavlink
        self._sender = SetpointSender([v.link for v in self.vehicles])  # the formation's batched setpoints
        self._event("phase", "connect", endpoints=expected)
        deadline = time.monotonic() + self.fc.connect_timeout
        while time.monotonic() < deadline:
            self._pump(0.1)
            if all(v.link.state.heartbeat_t is not None for v in self.vehicles):
                break
        missing = [f"{v.agent} ({v.link.endpoint})" for v in self.vehicles if v.link.state.heartbeat_t is None]
        if missing:
            raise UserError(f"no heartbeat within {self.fc.connect_timeout:g} s from vehicle(s) {', '.join(missing)}; "
                            "nothing was armed")
        for k, v in enumerate(self.vehicles):  # the streams the daemon uses (the clock needs SYSTEM_TIME from a few)
            for msg_id, hz in TELEMETRY_HZ + ((mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 10.0 if k < 3 else 1.0),):
                v.link.set_interval(msg_id, hz)
        deadline = time.monotonic() + 5.0
        while not self.clock.settled:
            if time.monotonic() > deadline:
                raise UserError("no SYSTEM_TIME from the vehicles: flight.clock 'sim' needs the SITL's time "
                                "(use clock: wall on hardware)")
            self._pump(0.05)
        self._event("phase", "connected", clock=self.clock.kind, rate=round(self.clock.rate, 3),
                    vehicle_boot_t={a: round(b, 4) for a, b in self._boot_t.items()})

    def _preflight(self) -> None:
        self.phase = "preflight"
        self._event("phase", "preflight")
        # mocap: every rigid body fresh and sane
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            self._pump(0.05)
            if np.all(self.now() - self.seen < self.lim.mocap_timeout) and self.frames > 10:
                break
        stale = [f"{v.agent} ({v.body})" for v in self.vehicles if not self.now() - self.seen[v.k] < self.lim.mocap_timeout]
        if stale:
            raise UserError(f"mocap does not see rigid body(ies) {', '.join(stale)} with a fresh, sane pose")
        for v in self.vehicles:
            s = v.link.state
            if s.attitude is None or s.voltage is None:
                self._wait(lambda v=v: v.link.state.attitude is not None and v.link.state.voltage is not None, 3.0,
                           f"vehicle {v.agent} sends no ATTITUDE / SYS_STATUS")
        problems = []
        for v in self.vehicles:
            s = v.link.state
            if s.armed:
                problems.append(f"vehicle {v.agent} is already armed")
            if s.voltage < self.lim.low_battery_voltage:
                problems.append(f"vehicle {v.agent}: battery {s.voltage:.2f} V below limits.low_battery_voltage "
                                f"{self.lim.low_battery_voltage:g} V")
            yaw_w = ned.yaw_world_of_quat(self.quat[v.k])
            h = ned.heading_offset(s.attitude[2], yaw_w)
            _, (roll_m, pitch_m, _) = ned.attitude_ned(self.quat[v.k], h)
            dh = math.degrees(abs(float(ned.wrap(h - v.expected_heading))))
            tilt = math.degrees(max(abs(roll_m - s.attitude[0]), abs(pitch_m - s.attitude[1])))
            if dh > self.lim.heading_limit or tilt > 10.0:
                problems.append(f"vehicle {v.agent}: its attitude disagrees with rigid body {v.body} by {dh:.0f} deg "
                                f"heading / {tilt:.0f} deg tilt (swapped rigid bodies, or vehicles.{v.agent}."
                                "heading_offset_deg wrong?)")
            v.h = h
            if s.local_pos is not None:
                v.M = ned.world_to_ned(h)
                v.origin = self.pos[v.k] - v.M.T @ np.asarray(s.local_pos)
                v.relay_M, v.relay_h = v.M.copy(), h
        problems += self._start_problems()
        if problems:
            raise UserError("pre-flight: " + "; ".join(problems))
        want = {"FS_GCS_ENABLE": 5.0, "FS_GCS_TIMEOUT": self.lim.fs_gcs_timeout, "GUID_TIMEOUT": self.lim.guid_timeout,
                "SYSID_MYGCS": float(self.fc.gcs_sysid)}
        for v in self.vehicles:
            for name, value in want.items():
                if self.dry_run:
                    v.link.param_request(name)
                else:
                    v.link.param_set(name, value)
        self._wait(lambda: all(name in v.link.state.params for v in self.vehicles for name in want), 5.0,
                   "vehicles did not answer the failsafe parameter " + ("reads" if self.dry_run else "settings"))
        bad = [f"vehicle {v.agent}: {n} = {v.link.state.params[n]:g} (need {x:g})" for v in self.vehicles
               for n, x in want.items() if abs(v.link.state.params[n] - x) > 1e-3]
        if bad and not self.dry_run:
            raise UserError("pre-flight: failsafe parameters not accepted: " + "; ".join(bad))
        for b in bad:
            self._event("warning", b)
        self._event("phase", "preflight ok", heading_offsets_deg={v.agent: round(math.degrees(v.h), 2)
                                                                  for v in self.vehicles})

    def _start_problems(self) -> list[str]:
        """Start positions outside the geofence or closer than limits.min_separation: refused before
        anything is armed (flying there would trip the failsafe, or collide)."""
        p = self.start_positions()
        lo, hi = self.lim.geofence_min, self.lim.geofence_max
        out = [f"start position of vehicle {a} {p[k].round(3).tolist()} lies outside limits.geofence"
               for k, a in enumerate(self.f.ids) if np.any(p[k] < lo) or np.any(p[k] > hi)]
        for i in range(len(p)):
            for j in range(i + 1, len(p)):
                d = float(np.linalg.norm(p[i] - p[j]))
                if d < self.lim.min_separation:
                    out.append(f"start positions of vehicles {self.f.ids[i]} and {self.f.ids[j]} are {d:.3f} m apart "
                               f"(limits.min_separation {self.lim.min_separation:g} m)")
        return out

    def _wait(self, pred, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                raise UserError(what)
            self._pump(0.02)

    def _command_all(self, vehicles, send, cmd_id: int, what: str, tries: int = 3) -> None:
        for v in vehicles:
            for attempt in range(tries):
                send(v)
                deadline = time.monotonic() + 1.5
                while cmd_id not in v.link.state.acks and time.monotonic() < deadline:
                    self._pump(0.01)
                ack = v.link.state.acks.get(cmd_id)
                if ack is not None:
                    break
            if ack is None or ack[0] != 0:
                res = "no answer" if ack is None else f"result {ack[0]}"
                raise Abort(f"vehicle {v.agent} refused {what} ({res})")
            self._event("command", f"{v.agent}: {what} accepted")

    def _takeoff(self) -> None:
        self.phase = "takeoff"
        self._event("phase", "takeoff", mode=self.fc.takeoff)
        vs = self.vehicles
        self._command_all(vs, lambda v: v.link.set_mode("GUIDED"), mavlink.MAV_CMD_DO_SET_MODE, "GUIDED")
        groups = [[v] for v in vs] if self.fc.takeoff == "staggered" else [vs]
        for g, group in enumerate(groups):
            self._command_all(group, lambda v: v.link.arm(), mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "arm")
            self._command_all(group, lambda v: v.link.takeoff(self.fc.takeoff_height), mavlink.MAV_CMD_NAV_TAKEOFF,
                              f"takeoff to {self.fc.takeoff_height:g} m")
            if g + 1 < len(groups):
                self._sleep(self.fc.stagger)
        t_end = self.now() + 15.0 + self.fc.takeoff_height / 0.3
        while self.now() < t_end:
            self._pump(0.05)
            if np.all(self.pos[:, 2] > self.fc.takeoff_height - 0.1):
                return
        low = [v.agent for v in vs if not self.pos[v.k, 2] > self.fc.takeoff_height - 0.1]
        raise Abort(f"vehicle(s) {', '.join(low)} did not reach the takeoff height")

    def _sleep(self, run_seconds: float) -> None:
        t_end = self.now() + run_seconds
        while self.now() < t_end:
            self._pump(0.02)

    def _hover(self) -> None:
        self.phase = "hover"
        self._event("phase", "hover")
        need = self.fc.hover_time
        t_end = self.now() + need + 20.0
        good_since = None
        while self.now() < t_end:
            self._pump(0.05)
            ok = (np.all(np.abs(self.pos[:, 2] - self.fc.takeoff_height) < 0.15)
                  and np.all(np.linalg.norm(self.vel, axis=1) < 0.25))
            good_since = (good_since or self.now()) if ok else None
            if good_since is not None and self.now() - good_since >= need:
                return
        raise Abort("the hover did not settle (mocap)")

    def _fix_frames(self) -> None:
        """Each vehicle's local NED frame, from its mocap heading and its own reported heading."""
        self.phase = "fix_frames"
        samples: dict[int, list[float]] = {v.k: [] for v in self.vehicles}
        t_end = self.now() + 0.5
        while self.now() < t_end:
            self._pump(0.02)
            for v in self.vehicles:
                if v.link.state.attitude is not None:
                    samples[v.k].append(ned.heading_offset(v.link.state.attitude[2],
                                                           ned.yaw_world_of_quat(self.quat[v.k])))
        frames = {}
        for v in self.vehicles:
            v.h = ned.circular_mean(samples[v.k]) if samples[v.k] else v.h
            v.M = ned.world_to_ned(v.h)
            v.yaw_hold = float(v.link.state.attitude[2])
            q = ned.local_frame_quat(v.h)
            frames[v.agent] = {"q_local_to_world": q.tolist(), "heading_offset_deg": math.degrees(v.h),
                               "yaw_hold_ned_deg": math.degrees(v.yaw_hold), "samples": len(samples[v.k]),
                               "leader": v.leader}
        self.local_frames = np.array([frames[a]["q_local_to_world"] for a in self.f.ids])
        self.rec.write_local_frames(frames)
        self._event("frames", "local NED frames fixed", offsets_deg={a: round(frames[a]["heading_offset_deg"], 2)
                                                                     for a in frames})

    def start_positions(self) -> np.ndarray:
        if self.fc.start_positions is not None:
            p = np.array([self.fc.start_positions[a] for a in self.f.ids], float)
        elif self.s.simulation is not None:
            p = np.array(self.s.simulation.initial, float)
        else:
            p = self.pos.copy()
        if self.f.dimension == 2:
            p[:, 2] = self.fc.altitude or self.fc.takeoff_height
        return p

    def _goto_start(self) -> None:
        self.phase = "goto_start"
        self.targets = self.start_positions()
        lo, hi = self.lim.geofence_min, self.lim.geofence_max
        if np.any(self.targets < lo) or np.any(self.targets > hi):
            raise Abort("a start position lies outside limits.geofence")
        self._integ[:] = 0.0
        self._event("phase", "goto_start", targets={a: self.targets[k].round(3).tolist() for k, a in enumerate(self.f.ids)})
        t_end = self.now() + self.fc.start_timeout
        good_since = None
        while self.now() < t_end:
            self._pump(0.02)
            err = np.linalg.norm(self.pos - self.targets, axis=1)
            ok = np.all(err < self.fc.start_tolerance) and np.all(np.linalg.norm(self.vel, axis=1) < 0.1)
            good_since = (good_since or self.now()) if ok else None
            if good_since is not None and self.now() - good_since >= 1.0:
                return
        raise Abort(f"not at the start positions after {self.fc.start_timeout:g} s")

    #: m: the PI trackers integrate only within this distance of their target (integral separation)
    INTEG_RADIUS = 0.25

    def _track(self, k: int, target: np.ndarray, v_ff: np.ndarray, dt: float, gain: float) -> np.ndarray:
        """PI tracking of a world target on mocap -> world velocity (a biased vehicle would drift on P alone);
        the formation kernel's own PI (swarm.flight.setpoints.track), with this vehicle's integral."""
        return track(target, self.pos[k], v_ff, self._integ[k], gain, dt, self.INTEG_RADIUS,
                     self.lim.max_horizontal_speed, self.lim.max_vertical_speed)

    def _goto_step(self, t: float) -> None:
        dt = min(max(t - getattr(self, "_goto_t", t), 0.0), 0.1)
        self._goto_t = t
        for v in self.vehicles:
            if v.braking:
                self._send_hold(v, dt)
                continue
            vw = self._track(v.k, self.targets[v.k], np.zeros(3), dt, self.fc.position_gain)
            self._send_world_velocity(v, vw)

    def _clip(self, v_world: np.ndarray) -> np.ndarray:
        """limits.max_horizontal_speed / max_vertical_speed on world velocities (3,) or stacked (k, 3)."""
        return clip_world(v_world, self.lim.max_horizontal_speed, self.lim.max_vertical_speed)

    def _send_world_velocity(self, v: Vehicle, v_world: np.ndarray) -> None:
        v_ned = v.M @ self._clip(v_world)
        v.last_sp = v_ned
        if not self.dry_run:
            v.link.velocity_ned(self._boot_ms(v), v_ned, v.yaw_hold)

    def _relay_mocap(self) -> None:
        """`relay_mocap`: each vehicle's own mocap pose in its own NED frame, as an indoor vehicle's
        external position estimate (VISION_POSITION_ESTIMATE or ATT_POS_MOCAP)."""
        now = self.now()
        usec = int(max(now, 0.0) * 1e6)
        for v in self.vehicles:
            if v.origin is None or v.relay_M is None or not now - self.seen[v.k] < self.lim.mocap_timeout:
                continue
            p_ned = v.relay_M @ (self.pos[v.k] - v.origin)
            q_ned, rpy = ned.attitude_ned(self.quat[v.k], v.relay_h)
            if self.relay.message == "ATT_POS_MOCAP":
                v.link.att_pos_mocap(usec, q_ned, p_ned)
            else:
                v.link.vision_position(usec, p_ned, rpy)

    def _boot_ms(self, v: Vehicle) -> int:
        return int(v.link.state.time_boot_ms or 0)

    def _resend(self) -> None:
        """Keep-alive: the last setpoints again (the hold of braking vehicles)."""
        if self.dry_run:
            return
        for v in self.vehicles:
            if v.braking:
                self._send_hold(v, 0.0)
            else:
                v.link.velocity_ned(self._boot_ms(v), v.last_sp, v.yaw_hold)

    def _mocap_fresh(self, v: Vehicle) -> bool:
        return self.now() - self.seen[v.k] < self.lim.mocap_timeout

    def _brake(self, v: Vehicle, why: str) -> None:
        """Stop and hold: on mocap while the vehicle's own pose is fresh (PI on its pose, with its
        disturbance estimate as feed-forward, so a biased velocity estimate does not make it drift),
        else on its own position estimate (a LOCAL_NED position target)."""
        if v.braking:
            return
        v.braking = True
        v.hold_world = self.pos[v.k].copy() if self._mocap_fresh(v) else None
        if v.hold_world is not None and self.f.dimension == 2:
            v.hold_world[2] = self.fc.altitude or self.fc.takeoff_height
        v.hold_ned = None
        self._event("brake", f"{v.agent}: {why}", vehicle=v.agent, on="mocap" if v.hold_world is not None else "onboard")
        self._send_hold(v, 0.0)

    def _disturbance_world(self, v: Vehicle) -> np.ndarray:
        """A follower's velocity disturbance in the world from its (frozen) estimate: the law's w_hat
        converges to Q^T (w - v*), so w = Q w_hat + v*; zero for leaders (their PI integral holds theirs)."""
        if self.controller is None or v.k not in self.f.followers or self._formation_t0 is None:
            return np.zeros(3)
        r = list(self.f.followers).index(v.k)
        w = v.M.T @ self.controller.w_hat[r] + self.s.leader_velocity(self._law_t_prev or 0.0)
        if self.f.dimension == 2:
            w[2] = 0.0
        return w

    def _send_hold(self, v: Vehicle, dt: float) -> None:
        if v.hold_world is not None and self._mocap_fresh(v):
            vw = self._track(v.k, v.hold_world, -self._disturbance_world(v), min(dt, 0.1), self.fc.position_gain)
            self._send_world_velocity(v, vw)
            return
        if v.hold_ned is None:  # its own mocap is gone (or went while holding on it): hold on its own estimate
            v.hold_world = None
            lp = v.link.state.local_pos
            v.hold_ned = np.asarray(lp, float) if lp is not None else None
        v.last_sp = np.zeros(3)
        if self.dry_run:
            return
        if v.hold_ned is not None:
            v.link.position_ned(self._boot_ms(v), v.hold_ned, v.yaw_hold)
        else:
            v.link.velocity_ned(self._boot_ms(v), np.zeros(3), v.yaw_hold)

    def _release(self, v: Vehicle) -> None:
        if v.braking:
            v.braking = False
            v.hold_ned = None
            v.hold_world = None
            self._event("release", f"{v.agent}: mocap back", vehicle=v.agent)

    # ------------------------------------------------------------------ the formation phase
    def _make_controller(self, local_frames: np.ndarray) -> FormationController:
        gains = self.s.control
        caps = [self.lim.max_horizontal_speed] + ([self.lim.max_vertical_speed] if self.f.dimension == 3 else [])
        vmax = min([c for c in [gains.v_max] + caps if c is not None])
        return FormationController(self.f, replace(gains, v_max=vmax), local_frames)

    def _formation(self) -> None:
        self.controller = self._make_controller(self.local_frames)
        self._Ms = np.stack([v.M for v in self.vehicles])  # world -> each vehicle's NED frame
        self._F = np.asarray(self.f.followers, dtype=np.int64)
        self._L = np.asarray(self.f.leaders, dtype=np.int64)
        self._all_k = np.arange(self.f.n)
        # the kernel's constants, typed once (an int would make numba compile a new version mid-flight)
        self._sp_consts = (self.f.dimension == 2, float(self.fc.altitude or self.fc.takeoff_height),
                           float(self.fc.altitude_gain), float(self.fc.leader_gain), float(self.INTEG_RADIUS),
                           float(self.lim.max_horizontal_speed), float(self.lim.max_vertical_speed))
        self._yaw_hold = np.array([v.yaw_hold for v in self.vehicles])
        g = self.controller.gains
        self.rec.write_law({"gains": {"kp": g.kp, "ke": g.ke, "alpha": g.alpha, "v_max": g.v_max},
                            "local_frames": {a: self.local_frames[k].tolist() for k, a in enumerate(self.f.ids)}})
        self.rec.start_formation()
        # leaders follow their plan from their start targets (exact leader-leader distances)
        self._leader_p = (self.targets if hasattr(self, "targets") else self.pos).copy()
        self._integ[:] = 0.0
        self.phase = "formation"
        self._event("phase", "formation", duration=self.fc.duration)
        t_end = self.now() + self.fc.duration
        while self.now() < t_end:
            self._pump(0.02)

    def _dry_run_formation(self) -> None:
        """--dry-run: live mocap and links, nothing armed or sent; the law runs on the poses as they are."""
        for v in self.vehicles:
            v.M = ned.world_to_ned(v.h)
            v.yaw_hold = float(v.link.state.attitude[2])
        self.local_frames = np.array([ned.local_frame_quat(v.h) for v in self.vehicles])
        self.rec.write_local_frames({v.agent: {"q_local_to_world": self.local_frames[v.k].tolist(),
                                               "heading_offset_deg": math.degrees(v.h)} for v in self.vehicles})
        self._formation()

    def _formation_step(self, t_run: float, t_arrival: float, t_udp: float | None = None) -> None:
        if self._formation_t0 is None:
            self._formation_t0 = t_run
        t = t_run - self._formation_t0
        dt = 0.0 if self._law_t_prev is None else t - self._law_t_prev
        if self._law_t_prev is not None and dt <= 0:
            return  # a frame out of order or duplicated: the law needs time to advance
        self._law_t_prev = t
        f = self.f
        braking = np.fromiter((v.braking for v in self.vehicles), bool, f.n)
        freeze = braking[self._F]
        try:
            u = self.controller.step(self.pos, dt, freeze)
        except GeometryFault as e:
            raise Abort(f"geometry fault: {e}", brake=True) from None
        v_plan = np.asarray(self.s.leader_velocity(t), dtype=float)
        step = min(dt, 0.1)
        self._leader_p += v_plan * dt  # the leaders' planned positions (eq. 29's common velocity)
        # every vehicle's NED setpoint in one kernel (swarm.flight.setpoints): followers from the law (their
        # frames; a separate altitude loop in 2D), leaders PI on their plan (no windup), speed limits
        vn = np.empty((f.n, 3))
        planar, alt, alt_gain, gain, radius, vmax_h, vmax_v = self._sp_consts
        if not formation_setpoints(u, self.pos, self._F, self._L, self._Ms, planar, alt, alt_gain, self._leader_p,
                                   v_plan, gain, self._integ, braking, float(step), radius, vmax_h, vmax_v, vn):
            raise Abort("non-finite command from the law", brake=True)
        if not self.dry_run:  # one packed batch (swarm.vehicles.mavlink.mavpack: byte-identical to pymavlink, ~2 us a vehicle)
            go = self._all_k[~braking]
            boot = np.fromiter((v.link.state.time_boot_ms or 0 for v in self.vehicles), np.int64, f.n)
            self._sender.send(go, boot[go], MASK_VELOCITY_YAW, 0.0, vn[go], self._yaw_hold[go])
        if braking.any():
            for v in self.vehicles:
                if v.braking:
                    self._send_hold(v, step)
        latency = (time.perf_counter() - t_arrival) * 1e3
        self.latencies.append(latency)
        if t_udp is not None:
            self.latencies_udp.append((time.monotonic() - t_udp) * 1e3)
        for v in self.vehicles:
            if not v.braking:
                v.last_sp = vn[v.k]
        self.u_last = u
        speeds = np.linalg.norm(self.vel, axis=1)
        for v in self.vehicles:
            if speeds[v.k] > v.max_speed:
                v.max_speed = float(speeds[v.k])
        sp = np.array([v.last_sp for v in self.vehicles])
        # recorded by _flush_records once the whole batch is handled (the setpoints are out already)
        self._pending_law = (t, dt, self.pos.copy(), freeze, u, self.controller.w_hat.copy(), sp, braking, latency)

    # ------------------------------------------------------------------ failsafes
    def _check_failsafes(self, now: float) -> None:
        """Every loop pass: mocap ages, brakes, geofence, separation (stacked, cheap); at 20 Hz of the run
        clock: links, arming, battery and heading, which change with 1-10 Hz telemetry."""
        if self.landing:
            return
        if self._due("link_checks", self.clock.wall_interval(0.05)):
            self._check_links(now)
        self._check_mocap(now)

    def _check_links(self, now: float) -> None:
        wall = time.monotonic()
        last = self.clock.last_sample_wall
        if last is not None and wall - last > max(3.0, self.lim.link_timeout):  # the SITL's clock stopped
            raise Abort(f"no SYSTEM_TIME from any vehicle for {wall - last:.1f} s (wall): every link is lost")
        flying = self.phase in ("hover", "fix_frames", "goto_start", "formation") and not self.dry_run
        for v in self.vehicles:
            hb = v.link.state.heartbeat_t
            # age in the run clock, which stops with a stalled SITL (SimClock.now), so only this link's
            # own silence counts
            if hb is None or now - self.clock.at(hb) > self.lim.link_timeout:
                raise Abort(f"link to vehicle {v.agent} lost (no heartbeat for {self.lim.link_timeout:g} s): "
                            "landing the others; it lands by its GCS failsafe", exclude=(v.k,))
            if flying and not v.link.state.armed:
                raise Abort(f"vehicle {v.agent} disarmed in flight (emergency stop or a reboot?): landing the others",
                            exclude=(v.k,))
            volt = v.link.state.voltage
            if volt is not None and volt < self.lim.low_battery_voltage and not self.dry_run:
                raise Abort(f"vehicle {v.agent}: battery {volt:.2f} V below {self.lim.low_battery_voltage:g} V")
        if self.phase == "formation" and not self.dry_run:
            self._check_headings(now)

    def _check_headings(self, now: float) -> None:
        """Each vehicle's reported heading against its rigid body's, through its fixed offset h (stacked)."""
        lost = now - self.seen > self.lim.mocap_timeout
        yaw_ned = np.array([np.nan if (a := v.link.state.attitude) is None else a[2] for v in self.vehicles])
        dh = heading_disagreement_deg(yaw_ned, self.quat, np.array([v.h for v in self.vehicles], dtype=float))
        dh[lost | ~np.isfinite(dh)] = 0.0
        worst = int(np.argmax(dh))
        if dh[worst] > self.lim.heading_limit:
            raise Abort(f"vehicle {self.vehicles[worst].agent}: heading disagrees with its rigid body by "
                        f"{dh[worst]:.0f} deg")
        for k in np.flatnonzero(dh > self.lim.heading_warn):
            v = self.vehicles[k]
            if now - v.heading_warned > 5.0:
                v.heading_warned = now
                self._event("warning", f"vehicle {v.agent}: heading disagrees with its rigid body by {dh[k]:.1f} deg")

    def _check_mocap(self, now: float) -> None:
        age = now - self.seen
        lost = age > self.lim.mocap_timeout
        if np.any(age > self.lim.mocap_land_timeout):
            names = [self.f.ids[k] for k in np.flatnonzero(age > self.lim.mocap_land_timeout)]
            raise Abort(f"mocap lost rigid body(ies) of {', '.join(names)} for {self.lim.mocap_land_timeout:g} s")
        # brake only where the daemon flies the vehicles by velocity: in takeoff / hover / fix_frames they
        # hold (or climb) on their own, and a hold target would cut a takeoff short
        brake = brake_mask(lost, self._sees, steering=self.phase in ("goto_start", "formation", "dry_run"),
                           observers=self.phase in ("formation", "dry_run"))
        if brake.any() or any(v.braking for v in self.vehicles):
            for v in self.vehicles:
                if brake[v.k]:
                    self._brake(v, "mocap lost" if lost[v.k] else "a neighbour's mocap is lost")
                elif v.braking:
                    self._release(v)
        if self.dry_run or self.phase not in ("goto_start", "formation", "hover", "fix_frames"):
            return
        P = self.pos
        out = fence_breaches(P, self.lim.geofence_min, self.lim.geofence_max, known=~lost)
        if out.size:
            raise Abort(f"geofence breach by vehicle(s) {', '.join(self.f.ids[k] for k in out)}", brake=True)
        i, j, d = closest_pair(P)
        if d < self.lim.min_separation:
            raise Abort(f"vehicles {self.f.ids[i]} and {self.f.ids[j]} {d:.3f} m apart "
                        f"(limits.min_separation {self.lim.min_separation:g} m)", brake=True)

    # ------------------------------------------------------------------ landing and stopping
    def _land_all(self, reason: str, exclude: tuple[int, ...] = (), brake: bool = False) -> None:
        """LAND every armed vehicle (after a 1 s brake if asked) and wait for touchdown and disarm.

        ``exclude``: vehicles the daemon cannot command (link lost) or that are already down; a
        lost one that is still armed is watched: when its link comes back it is sent LAND too (it
        should be landing by its own GCS failsafe), and the wait lasts until it reports disarmed or
        flight.land_timeout passes.  If the event loop itself fails while landing (a bug in the
        frame path), landing continues on the links alone."""
        if self.dry_run or not self.vehicles:
            return
        self.landing = True
        prev_phase, self.phase = self.phase, "land"
        self._event("phase", f"land all ({reason})", exclude=[self.f.ids[k] for k in exclude])
        todo = [v for v in self.vehicles if v.k not in exclude and v.link.state.armed]
        lost = [v for v in self.vehicles if v.k in exclude and v.link.state.armed]
        if not todo and not lost:
            return
        lost_hb = {v.k: v.link.state.heartbeat_t for v in lost}
        self._landing_pump = self._pump
        try:
            if brake and todo:
                for v in todo:
                    v.braking = False
                    self._brake(v, "before landing")
                self._brake_t = t_brake = self.now()
                while self.now() < t_brake + 1.0:
                    self._land_pump(0.02)
                self._brake_t = None
                for v in todo:
                    v.braking = False
            for v in todo:
                v.link.set_mode("LAND")
            t_end = self.now() + self.fc.land_timeout
            last_send = time.monotonic()
            landed = not todo
            while self.now() < t_end:
                self._land_pump(0.05)
                if time.monotonic() - last_send > 0.5:  # repeat until the vehicle reports LAND
                    for v in todo:
                        if v.link.state.armed and v.link.state.mode != 9:
                            v.link.set_mode("LAND")
                    for v in lost:
                        s = v.link.state
                        if s.heartbeat_t != lost_hb[v.k] and s.armed and s.mode != 9:
                            self._event("command", f"{v.agent}: link back, still armed: LAND")
                            v.link.set_mode("LAND")
                    last_send = time.monotonic()
                if not landed and not any(v.link.state.armed for v in todo):
                    landed = True
                    self._event("phase", "landed and disarmed")
                if landed and not any(v.link.state.armed for v in lost):
                    for v in lost:
                        self._event("vehicle", f"{v.agent}: link back, reports disarmed (landed by its own failsafe)")
                    return
            for v in todo:
                if v.link.state.armed and self.pos[v.k, 2] < 0.08:
                    v.link.disarm(force=True)
                    self._event("command", f"{v.agent}: on the floor but armed after the land timeout: force disarm")
            self._land_pump(0.5)
            still = [v.agent for v in todo if v.link.state.armed]
            if still:
                self._event("error", f"vehicle(s) {', '.join(still)} still armed after landing (LAND commanded)")
            gone = [v.agent for v in lost if v.link.state.armed]
            if gone:
                self._event("error", f"vehicle(s) {', '.join(gone)}: no link; last reported armed (their GCS failsafe, "
                                     f"FS_GCS_ENABLE = 5 set before takeoff, lands them)")
        except KeyboardInterrupt:
            raise
        finally:
            self.phase = "landed" if prev_phase != "land" else self.phase

    def _land_pump(self, timeout: float) -> None:
        """The event loop while landing; if it raises (a bug in the frame path), the links alone."""
        try:
            self._landing_pump(timeout)
        except (KeyboardInterrupt, Abort):
            raise
        except Exception as e:  # noqa: BLE001 - landing must go on
            if self._landing_pump == self._bare_pump:
                raise
            self._event("exception", f"while landing: {type(e).__name__}: {e}; landing on the links alone")
            self._landing_pump = self._bare_pump
            for v in self.vehicles:
                v.link.on_message = None  # the links still track state; the callbacks may be what failed

    def _bare_pump(self, timeout: float) -> None:
        """Links only: read every vehicle, send the GCS heartbeat at 1 Hz, nothing else."""
        deadline = time.monotonic() + timeout
        fds = [v.link.fileno() for v in self.vehicles if v.link.fileno() is not None]
        while True:
            try:
                select.select(fds, [], [], max(0.0, min(deadline - time.monotonic(), 0.01)))
            except (InterruptedError, OSError, ValueError):
                pass
            wall = time.monotonic()
            for v in self.vehicles:
                v.link.poll(wall)
            if self._due("heartbeat", min(1.0, self.clock.wall_interval(1.0))):
                for v in self.vehicles:
                    v.link.heartbeat()
            self.rec.tlog.flush()
            if time.monotonic() >= deadline:
                return

    def _estop_all(self, reason: str) -> None:
        """Emergency motor stop: force disarm + flight termination, repeated until every vehicle reports
        disarmed (at most 1.5 s of wall time)."""
        self._event("estop", f"emergency motor stop of all vehicles ({reason})")
        first = time.monotonic()
        deadline = first + 1.5
        todo = list(self.vehicles)
        while todo and time.monotonic() < deadline:
            for v in todo:
                v.link.disarm(force=True)
                v.link.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1)
            t_next = time.monotonic() + 0.1
            while time.monotonic() < t_next:
                time.sleep(0.01)
                for v in self.vehicles:
                    v.link.poll()
            todo = [v for v in todo if v.link.state.armed or (v.link.state.heartbeat_t or 0.0) < first]
            self.rec.tlog.flush()
        if todo:
            self._event("error", f"emergency stop not confirmed by vehicle(s) {', '.join(v.agent for v in todo)}")
        else:
            self._event("estop", "every vehicle reports disarmed")

    # ------------------------------------------------------------------ status and report
    def _print_status(self, now: float) -> None:
        wall = time.monotonic()
        f = self.f
        norm = self.err_norm[-1] if self.err_norm else float("nan")
        lines = [f"t={now:7.2f} phase={self.phase:<10} |e|={norm:.4f} frames={self.frames}"]
        ur = {i: r for r, i in enumerate(f.followers)}
        err = f_of_positions(self.pos, f.edges, f.rho) - f.f_star
        for v in self.vehicles:
            s = v.link.state
            link_age = (wall - s.heartbeat_t) if s.heartbeat_t else float("nan")
            u = np.linalg.norm(self.u_last[ur[v.k]]) if v.k in ur else np.linalg.norm(v.last_sp)
            mine = (f.edges[:, 0] == v.k) | (f.edges[:, 1] == v.k)  # its edges' errors: its local error norm
            lines.append(f"  {v.agent:>4} {MODE_NAMES.get(s.mode, s.mode)!s:<9} {'ARMED' if s.armed else 'disarmed':<8}"
                         f" link {link_age:5.2f}s mocap {now - self.seen[v.k]:5.2f}s |u| {u:5.3f}"
                         f" |e_i| {float(np.linalg.norm(err[mine])):6.4f}{' BRAKE' if v.braking else ''}")
        if sys.stdout.isatty():
            print("\x1b[2J\x1b[H" + "\n".join(lines), flush=True)
        elif self._due("status_line", 5.0):
            print(lines[0], flush=True)

    def _finish(self, status: str) -> None:
        lat = np.array(self.latencies)
        t = np.array(self.err_t)
        norm = np.array(self.err_norm)
        tail = norm[t >= t[-1] * 0.9] if t.size else norm
        self.summary = {
            "name": self.s.name,
            "status": status,
            "dry_run": self.dry_run,
            "dimension": self.f.dimension,
            "clock": self.clock.kind,
            "clock_rate": self.clock.rate,
            "frames": self.frames,
            "formation_frames": int(t.size),
            "frames_skipped_by_law": self.skipped_frames,
            "formation_duration_s": float(t[-1]) if t.size else 0.0,
            "error_norm_initial": float(norm[0]) if norm.size else None,
            "error_norm_final": float(norm[-1]) if norm.size else None,
            "error_norm_settled_mean": float(tail.mean()) if tail.size else None,
            "settling_time_s": settling_time(t, norm) if t.size > 1 else None,
            "max_speed": {v.agent: v.max_speed for v in self.vehicles},
            "latency_ms": ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}
                           if self.latencies else None),
            "cpu_ms_per_frame": float(np.mean(self.cpu) * 1e3) if self.cpu else None,
            "failsafes": self.failsafes,
            "w_hat_final": ({self.f.ids[i]: self.controller.w_hat[r].tolist() for r, i in enumerate(self.f.followers)}
                            if self.controller is not None else None),
            "vehicles_armed_at_end": [v.agent for v in self.vehicles if v.link.state.armed],
        }
        try:
            self.rec.write_summary(self.summary)
        finally:
            self.rec.close()
            for v in self.vehicles:
                v.link.close()
            if self._src is not None:
                try:
                    self._src.close()
                except Exception:  # noqa: BLE001
                    pass
