"""Replay: the ground station's sensing and law run on recorded poses, as fast as they go.

The same data path as flight (:class:`swarm.core.controller.FormationController`): a mocap frame ->
local bearings -> law -> velocity setpoint in each follower's own frame. Each follower's local
frame is fixed, as the paper's Q_i is: the heading (yaw-only) frame of its rigid body at its
first valid pose (or a frame given by the caller, e.g. the one a flight recorded). The estimate
is integrated with the recording's own time steps.

Lost bodies: their position columns and the error columns of their edges are empty; a follower
that is lost or lost a neighbour holds its estimate and its setpoint is a brake (zero), as the
daemon would command. Poses the mocap health check rejects (speed jumps, bad quaternions)
count as lost.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from swarm import __version__
from swarm.config.scenario import Scenario
from swarm.core.controller import FormationController
from swarm.errors import GeometryFault, UserError
from swarm.core.formation import f_of_positions
from swarm.core.metrics import error_metrics
from swarm.mocap.health import MocapHealth
from swarm.mocap.source import PoseFrame
from swarm.report.output import timeseries_header
from swarm.core.rotations import quat_from_yaw, yaw_of_quat


@dataclass
class ReplayResult:
    t: np.ndarray  # (T,) recording time, s
    positions: np.ndarray  # (T, n, 3) NaN where lost
    errors: np.ndarray  # (T, m) NaN where an end is lost
    w_hat: np.ndarray  # (T, n_f, 3) the estimate each command used
    u: np.ndarray  # (T, n_f, 3) law output, NaN for braking followers
    setpoints: np.ndarray  # (T, n_f, 3) what would be sent: u, or 0 while braking
    local_frames: np.ndarray  # (n, 4)
    frames_total: int
    lost_frames: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    faults: int = 0
    wall_time_s: float = 0.0


def replay(
    scenario: Scenario,
    frames: Iterable[PoseFrame],
    bodies: dict[str, str],
    local_frames: dict[str, np.ndarray] | None = None,
    max_speed: float = 8.0,
) -> ReplayResult:
    f = scenario.formation
    n, d = f.n, f.dimension
    names = [bodies[a] for a in f.ids]
    health = MocapHealth(names, max_speed=max_speed)
    fol = f.followers
    # followers affected by each agent's loss: itself and the followers that see it
    sees = np.zeros((len(fol), n), dtype=bool)
    for r, i in enumerate(fol):
        sees[r, i] = True
        for a, b in f.edges:
            if a == i:
                sees[r, b] = True
            elif b == i:
                sees[r, a] = True
    frames_q = np.full((n, 4), np.nan)
    if local_frames:
        for a, q in local_frames.items():
            frames_q[f.ids.index(str(a))] = q
    frames_q[f.leaders] = [1.0, 0.0, 0.0, 0.0]
    ctrl = None
    last = np.full((n, 3), np.nan)
    rows_t, rows_p, rows_e, rows_w, rows_u, rows_sp = [], [], [], [], [], []
    lost = dict.fromkeys(f.ids, 0)
    faults = 0
    t_prev = None
    t0 = time.perf_counter()
    total = 0
    nan3 = np.full((len(fol), 3), np.nan)
    for frame in frames:
        total += 1
        frame = health.update(frame)
        p = np.full((n, 3), np.nan)
        q = np.full((n, 4), np.nan)
        for k, name in enumerate(names):
            b = frame.bodies.get(name)
            if b is not None and b.valid:
                p[k], q[k] = b.position, b.quaternion
            else:
                lost[f.ids[k]] += 1
        valid = np.isfinite(p).all(axis=1)
        last[valid] = p[valid]
        new = valid & np.isnan(frames_q[:, 0])
        if new.any():
            frames_q[new] = quat_from_yaw(yaw_of_quat(q[new]))
        pd = p.copy()
        if d == 2:
            pd[:, 2] = 0.0
        err = f_of_positions(pd[:, :d], f.edges, f.rho) - f.f_star  # NaN where an end is lost
        w_used, u_row, sp = nan3.copy(), nan3.copy(), np.zeros((len(fol), 3))
        if ctrl is None and np.isfinite(frames_q).all() and np.isfinite(last).all():
            ctrl = FormationController(f, scenario.control, frames_q)
        if ctrl is not None:
            dt = 0.0 if t_prev is None else max(0.0, frame.t - t_prev)
            braking = (sees & ~valid[None, :]).any(axis=1)
            try:
                u = ctrl.step(last, dt, freeze=braking)
                w_used = ctrl.w_hat.copy()  # the estimate this command used
                u_row = u.copy()
                u_row[braking] = np.nan
                sp = np.where(braking[:, None], 0.0, u)
            except GeometryFault:
                faults += 1
            t_prev = frame.t
        rows_t.append(frame.t)
        rows_p.append(p)
        rows_e.append(err)
        rows_w.append(w_used)
        rows_u.append(u_row)
        rows_sp.append(sp)
    if total == 0:
        raise UserError("the recording holds no frames")
    st = health.status(rows_t[-1])
    return ReplayResult(
        t=np.array(rows_t), positions=np.array(rows_p), errors=np.array(rows_e), w_hat=np.array(rows_w),
        u=np.array(rows_u), setpoints=np.array(rows_sp), local_frames=frames_q, frames_total=total,
        lost_frames=lost, rejected={a: int(st[bodies[a]].rejected_speed + st[bodies[a]].rejected_nan
                                            + st[bodies[a]].rejected_quat) for a in f.ids},
        faults=faults, wall_time_s=time.perf_counter() - t0,
    )


def write_replay(out: Path, scenario: Scenario, res: ReplayResult, source: str) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    f = scenario.formation
    header = timeseries_header(scenario)
    for i in f.followers:
        a = f.ids[i]
        header += [f"sp_{a}_x", f"sp_{a}_y", f"sp_{a}_z"]
    T = len(res.t)
    table = np.concatenate(
        [res.t[:, None], res.positions.reshape(T, -1), res.errors, res.w_hat.reshape(T, -1), res.u.reshape(T, -1),
         res.setpoints.reshape(T, -1)], axis=1,
    )
    with open(out / "timeseries.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in table:
            w.writerow(["" if not np.isfinite(x) else f"{x:.10g}" for x in r])
    complete = np.isfinite(res.errors).all(axis=1)
    norm = np.linalg.norm(res.errors[complete], axis=1)
    tc = res.t[complete]
    summary = {
        "name": scenario.name,
        "version": __version__,
        "source": source,
        "dimension": f.dimension,
        "frames": res.frames_total,
        "frames_all_tracked": int(complete.sum()),
        "lost_frames": res.lost_frames,
        "rejected_poses": res.rejected,
        "geometry_faults": res.faults,
        "local_frames": {f.ids[i]: res.local_frames[i].tolist() for i in f.followers},
        **error_metrics(tc, norm),
        "max_abs_error_final": float(np.abs(res.errors[complete][-1]).max()) if norm.size else None,
        "wall_time_s": res.wall_time_s,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
