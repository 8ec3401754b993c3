"""What the operator sees while a flight runs, and the run's summary (the daemon's `StatusReport` part)."""
from __future__ import annotations

import sys
from typing import Any

import numpy as np

from swarm.core.formation import f_of_positions
from swarm.core.metrics import error_metrics


class StatusReport:
    """Mixed into `FlightDaemon`."""

    def _print_status(self, now: float) -> None:
        wall = self.mono()
        f = self.f
        norm = self.err_norm[-1] if self.err_norm else float("nan")
        lines = [f"t={now:7.2f} phase={self.phase:<10} |e|={norm:.4f} frames={self.frames}"]
        ur = {i: r for r, i in enumerate(f.followers)}
        err = f_of_positions(self.pos, f.edges, f.rho) - f.f_star
        fl = self.fleet
        for v in self.vehicles:
            link_age = wall - fl.heard_t[v.k]  # NaN before the first heartbeat
            u = np.linalg.norm(self.u_last[ur[v.k]]) if v.k in ur else np.linalg.norm(v.last_sp)
            mine = (f.edges[:, 0] == v.k) | (f.edges[:, 1] == v.k)  # its edges' errors: its local error norm
            lines.append(f"  {v.agent:>4} {fl.mode_name(v.k)!s:<9} {'ARMED' if fl.armed[v.k] else 'disarmed':<8}"
                         f" link {link_age:5.2f}s mocap {now - self.seen[v.k]:5.2f}s |u| {u:5.3f}"
                         f" |e_i| {float(np.linalg.norm(err[mine])):6.4f}{' BRAKE' if v.braking else ''}")
        if sys.stdout.isatty():
            print("\x1b[2J\x1b[H" + "\n".join(lines), flush=True)
        elif self.timers.due("status_line", 5.0):
            print(lines[0], flush=True)

    def _summary(self, status: str) -> dict[str, Any]:
        lat = np.array(self.latencies)
        t = np.array(self.err_t)
        norm = np.array(self.err_norm)
        return {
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
            **error_metrics(t, norm, settled_fraction=0.9),  # the last tenth of the formation phase
            "max_speed": {v.agent: v.max_speed for v in self.vehicles},
            "latency_ms": ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}
                           if self.latencies else None),
            "cpu_ms_per_frame": float(np.mean(self.cpu) * 1e3) if self.cpu else None,
            "failsafes": self.failsafes,
            "w_hat_final": ({self.f.ids[i]: self.controller.w_hat[r].tolist() for r, i in enumerate(self.f.followers)}
                            if self.controller is not None else None),
            "vehicles_armed_at_end": [v.agent for v in self.vehicles if self.fleet.armed[v.k]],
            "link_drops": self._link_drops(),
            "mocap_drops": self._mocap_drops(),
        }

    def _mocap_drops(self) -> dict[str, int]:
        """The live pose source's counters of what it dropped or survived (those it has)."""
        src = getattr(self, "_src", None)
        out = {}
        for key in ("foreign", "bad", "stale", "restarts"):
            value = getattr(src, key, None)
            if isinstance(value, int):
                out[key] = value
        return out

    def _link_drops(self) -> dict[str, dict[str, int]]:
        """Per vehicle, what its link dropped (foreign datagrams, junk ...; empty for fleets without links)."""
        keys = ("foreign", "bad", "junk_bytes", "relocks", "other_sysid")
        out = {}
        for v in self.vehicles:
            st = self.fleet.stats(v.k)
            if st:
                out[str(v.agent)] = {key: int(st.get(key, 0)) for key in keys}
        return out
