"""The paper's kinematic model: single integrators with constant disturbances (eqs. 17 and 29).

Followers: ^i p_i' = ^i u_i + ^i w_i, i.e. in the world p_i' = Q_i ^i u_i + w_i. Leaders: held,
or moving with a piecewise-constant common velocity v*(t). Fixed step, forward Euler, vectorised
over agents; the law's estimate is integrated with the same step.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numba
import numpy as np

from swarm.config.scenario import Scenario
from swarm.core.controller import FormationController
from swarm.core.formation import f_of_positions
from swarm.core.metrics import settling_time  # noqa: F401 - re-export (moved to swarm.core.metrics)
from swarm.core.rotations import quat_to_matrix


@numba.njit(cache=True)
def _euler_step(p, u, rf, w, followers, leaders, vlead, dt):  # pragma: no cover - compiled
    for r in range(followers.shape[0]):
        i = followers[r]
        for a in range(3):
            v = rf[r, a, 0] * u[r, 0] + rf[r, a, 1] * u[r, 1] + rf[r, a, 2] * u[r, 2] + w[i, a]
            p[i, a] += v * dt
    for i in leaders:
        for a in range(3):
            p[i, a] += vlead[a] * dt


@dataclass
class SimResult:
    t: np.ndarray  # (T,)
    positions: np.ndarray  # (T, n, 3) world
    errors: np.ndarray  # (T, m) f - f* per edge, from positions
    w_hat: np.ndarray  # (T, n_f, 3) local frames
    u: np.ndarray  # (T, n_f, 3) local frames
    steps: int
    wall_time_s: float
    local_frames: np.ndarray  # (n, 4)


def simulate(
    scenario: Scenario,
    duration: float | None = None,
    local_frames: np.ndarray | None = None,
    progress: bool | None = None,
) -> SimResult:
    """Run the kinematic model of ``scenario.simulation``; sample every ``sample_dt`` and at the end."""
    sim = scenario.simulation
    if sim is None:
        raise ValueError("scenario has no simulation section")
    f = scenario.formation
    duration = sim.duration if duration is None else float(duration)
    dt = sim.dt
    frames = sim.local_frames if local_frames is None else np.asarray(local_frames, dtype=float)
    ctrl = FormationController(f, scenario.control, frames)
    rf = np.ascontiguousarray(quat_to_matrix(frames[f.followers]))
    p = sim.initial.copy()
    w = sim.disturbance
    steps = int(round(duration / dt))
    every = max(1, int(round(sim.sample_dt / dt)))
    n_samples = steps // every + 1 + (1 if steps % every else 0)
    ts = np.empty(n_samples)
    ps = np.empty((n_samples, f.n, 3))
    errs = np.empty((n_samples, f.m))
    whs = np.empty((n_samples, len(f.followers), 3))
    us = np.empty_like(whs)
    f_star = f.f_star
    d = f.dimension
    # leaders' velocity per step, piecewise constant
    seg_times = np.array([s.t_from for s in scenario.leaders_motion] + [np.inf])
    seg_vel = [np.zeros(3)] + [np.asarray(s.velocity, dtype=float) for s in scenario.leaders_motion]
    seg_idx, next_switch = 0, seg_times[0]
    vlead = seg_vel[0]
    followers, leaders = f.followers, f.leaders
    show = sys.stderr.isatty() if progress is None else progress
    t_wall0 = time.perf_counter()
    last_print = t_wall0
    row = 0

    def record(t: float, u: np.ndarray) -> None:
        nonlocal row
        ts[row] = t
        ps[row] = p
        errs[row] = f_of_positions(p[:, :d], f.edges, f.rho) - f_star
        whs[row] = ctrl.w_hat
        us[row] = u
        row += 1

    for k in range(steps):
        t = k * dt
        while t >= next_switch - 1e-12:
            seg_idx += 1
            vlead = seg_vel[seg_idx]
            next_switch = seg_times[seg_idx]
        u = ctrl.step(p, dt)  # dt since the previous step (ignored at k = 0)
        if k % every == 0:
            record(t, u)  # the estimate recorded is the one this command used
        _euler_step(p, u, rf, w, followers, leaders, vlead, dt)
        if show and time.perf_counter() - last_print > 1.0:
            last_print = time.perf_counter()
            print(f"\r  simulating {scenario.name}: {100 * (k + 1) / steps:5.1f} %", end="", file=sys.stderr)
    u = ctrl.step(p, dt)  # command at the final state
    record(steps * dt, u)
    if show:
        print(f"\r  simulating {scenario.name}: 100.0 %", file=sys.stderr)
    wall = time.perf_counter() - t_wall0
    return SimResult(
        t=ts[:row], positions=ps[:row], errors=errs[:row], w_hat=whs[:row], u=us[:row], steps=steps,
        wall_time_s=wall, local_frames=frames,
    )


def total_disturbance_local(scenario: Scenario, local_frames: np.ndarray, t: float) -> np.ndarray:
    """Q_i^T (w_i - v*(t)) per follower (n_f, 3): the constant total disturbance each follower's
    estimate converges to (Theorem 3), in that follower's own frame."""
    f, sim = scenario.formation, scenario.simulation
    v = scenario.leader_velocity(float(t))
    r = quat_to_matrix(np.asarray(local_frames)[f.followers])
    return np.einsum("kji,kj->ki", r, sim.disturbance[f.followers] - v)
