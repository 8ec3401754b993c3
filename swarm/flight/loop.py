"""The event loop's time and wait on real links (`PollLoopTime`), and its schedule (`Timers`).

`PollLoopTime` waits on every vehicle link's descriptor and the mocap source's with one `select.poll`
object, rebuilt once a second (a reconnecting tcp or serial link may change its descriptor); the
in-process fleet (`swarm/sim/fleet.py`) has its own `LoopTime` that steps the simulation instead.
"""
from __future__ import annotations

import select
import time
from typing import Callable

from swarm.vehicles.base import Fleet


class Timers:
    """Named periodic schedules on a monotonic clock."""

    def __init__(self, monotonic: Callable[[], float]):
        self.monotonic = monotonic
        self._next: dict[str, float] = {}

    def due(self, name: str, period: float) -> bool:
        """True once per ``period`` seconds; the schedule keeps its phase (no drift from the loop's
        lateness) unless it fell more than a period behind."""
        t = self.monotonic()
        nxt = self._next.get(name)
        if nxt is None or t >= nxt:
            self._next[name] = nxt + period if nxt is not None and t - nxt < period else t + period
            return True
        return False


class PollLoopTime:
    """Wall time and a poll over the fleet's descriptors and the mocap source's (``source()``: the
    current source or None)."""

    def __init__(self, fleet: Fleet, source: Callable[[], object]):
        self.fleet = fleet
        self._source = source
        self._timers = Timers(time.monotonic)
        self._poller = None
        self._links_poller = select.poll()  # without the mocap source (landing on the links alone)
        self._src_poller = select.poll()
        self._src_fd: int | None = None
        self._by_fd: dict[int, int] = {}

    monotonic = staticmethod(time.monotonic)

    def _poll_set(self):
        src = self._source()
        src_fd = src.fileno() if src is not None and hasattr(src, "fileno") else None
        if self._poller is None or src_fd != self._src_fd or self._timers.due("poll_set", 1.0):
            self._by_fd = self.fleet.descriptors()
            poller = select.poll()
            self._links_poller = select.poll()
            for fd in self._by_fd:
                poller.register(fd, select.POLLIN)
                self._links_poller.register(fd, select.POLLIN)
            self._src_fd = src_fd
            self._src_poller = select.poll()
            if src_fd is not None:
                poller.register(src_fd, select.POLLIN)
                self._src_poller.register(src_fd, select.POLLIN)
            self._poller = poller
        return self._poller

    def wait(self, timeout: float, mocap: bool = True) -> tuple[list[int] | None, bool]:
        poller = self._poll_set()
        if not mocap:
            poller = self._links_poller
        try:
            events = poller.poll(max(0.0, timeout) * 1e3)
        except InterruptedError:
            events = []
        by_fd = self._by_fd
        return [by_fd[fd] for fd, _ in events if fd in by_fd], mocap and self.mocap_waiting()

    def mocap_waiting(self) -> bool:
        return self._src_fd is not None and bool(self._src_poller.poll(0))
