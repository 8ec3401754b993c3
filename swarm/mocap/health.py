"""Mocap health: per-body pose age, measured rate, and rejection of implausible poses.

Runs on every mocap frame in the ground station (120 Hz, up to ~100 bodies), so the work per
frame is a handful of numpy operations over all bodies at once (:meth:`MocapHealth.check`);
:meth:`MocapHealth.update` is the PoseFrame wrapper.

A pose the source reports as valid is rejected (and handed on as lost: valid=False, NaN) if
  * it holds a NaN or inf (position or quaternion)                       -> `rejected_nan`
  * its quaternion norm is off 1 by more than `quat_tol`                  -> `rejected_quat`
  * reaching it from the body's last accepted pose needs a speed above
    `max_speed` (m/s): |p - p_last| / (t - t_last) > max_speed           -> `rejected_speed`
    (a marker swap or a ghost). If `relock_frames` consecutive speed rejections agree with
    each other (each within `max_speed` of the previous one), the body is re-locked on the
    new track: the last of them is accepted and becomes the reference. None disables that.
The first valid pose of a body is accepted (nothing to compare with).

Times are the frames' `t` (seconds); `status(now)` needs `now` on the same clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from swarm.mocap.source import PoseFrame
from swarm.mocap.synthetic import lost_pose


@dataclass(frozen=True)
class BodyHealth:
    """Health of one body at time `now` of :meth:`MocapHealth.status`."""

    name: str
    age: float  # s since the last accepted pose; inf if none yet
    rate: float  # Hz, accepted poses in the last `rate_window` seconds / rate_window
    accepted: int  # poses accepted so far
    lost: int  # frames in which the source reported the body lost (or absent)
    rejected_speed: int
    rejected_nan: int
    rejected_quat: int

    @property
    def rejected(self) -> int:
        return self.rejected_speed + self.rejected_nan + self.rejected_quat


class MocapHealth:
    """Per-body health monitor over a fixed list of body names (the PoseFrame keys)."""

    def __init__(
        self,
        names: Sequence[str],
        max_speed: float = 5.0,
        quat_tol: float = 1e-3,
        rate_window: float = 1.0,
        relock_frames: int | None = 30,
        rate_capacity: int = 1024,
    ) -> None:
        if max_speed <= 0 or quat_tol <= 0 or rate_window <= 0:
            raise ValueError("max_speed, quat_tol and rate_window must be positive")
        if relock_frames is not None and relock_frames < 1:
            raise ValueError("relock_frames must be >= 1 or None")
        self.names = list(names)
        self.index = {name: i for i, name in enumerate(self.names)}
        if len(self.index) != len(self.names):
            raise ValueError("MocapHealth body names must be unique")
        self.max_speed = float(max_speed)
        self.quat_tol = float(quat_tol)
        self.rate_window = float(rate_window)
        self.relock_frames = relock_frames
        n = len(self.names)
        self._last_p = np.full((n, 3), np.nan)
        self._last_t = np.full(n, -np.inf)
        self._cand_p = np.full((n, 3), np.nan)
        self._cand_t = np.full(n, -np.inf)
        self._cand_count = np.zeros(n, dtype=np.int64)
        self._times = np.full((n, int(rate_capacity)), -np.inf)  # ring buffer of accepted times
        self._head = np.zeros(n, dtype=np.int64)
        self.accepted = np.zeros(n, dtype=np.int64)
        self.lost = np.zeros(n, dtype=np.int64)
        self.rejected_speed = np.zeros(n, dtype=np.int64)
        self.rejected_nan = np.zeros(n, dtype=np.int64)
        self.rejected_quat = np.zeros(n, dtype=np.int64)
        self.last_mask = np.zeros(n, dtype=bool)  # accepted mask of the latest frame

    def _speeds(self, t: float, p: np.ndarray, ref_p: np.ndarray, ref_t: np.ndarray) -> np.ndarray:
        dist = np.linalg.norm(p - ref_p, axis=1)
        dt = t - ref_t
        with np.errstate(divide="ignore", invalid="ignore"):
            speed = np.where(dt > 0, dist / np.where(dt > 0, dt, 1.0), np.where(dist > 0, np.inf, 0.0))
        return np.where(np.isfinite(ref_t), speed, 0.0)  # no reference yet: anything goes

    def check(self, t: float, positions: np.ndarray, quaternions: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Vectorised core: one frame for all bodies (rows in `names` order); returns accepted (n,)."""
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        q = np.asarray(quaternions, dtype=float).reshape(-1, 4)
        v = np.asarray(valid, dtype=bool).reshape(-1)
        finite = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
        nan_bad = v & ~finite
        with np.errstate(invalid="ignore"):
            quat_bad = v & finite & (np.abs(np.linalg.norm(q, axis=1) - 1.0) > self.quat_tol)
        candidate = v & finite & ~quat_bad
        too_fast = candidate & (self._speeds(t, p, self._last_p, self._last_t) > self.max_speed)
        relocked = np.zeros_like(too_fast)
        if self.relock_frames is not None and too_fast.any():
            agrees = (self._cand_count > 0) & (self._speeds(t, p, self._cand_p, self._cand_t) <= self.max_speed)
            count = np.where(agrees, self._cand_count + 1, 1)
            self._cand_count = np.where(too_fast, count, self._cand_count)
            self._cand_p[too_fast] = p[too_fast]
            self._cand_t[too_fast] = t
            relocked = too_fast & (self._cand_count >= self.relock_frames)
        accepted = candidate & (~too_fast | relocked)

        self._last_p[accepted] = p[accepted]
        self._last_t[accepted] = t
        self._cand_count[accepted] = 0
        idx = np.flatnonzero(accepted)
        self._times[idx, self._head[idx]] = t
        self._head[idx] = (self._head[idx] + 1) % self._times.shape[1]
        self.accepted += accepted
        self.lost += ~v
        self.rejected_nan += nan_bad
        self.rejected_quat += quat_bad
        self.rejected_speed += too_fast & ~relocked
        self.last_mask = accepted
        return accepted

    def update(self, frame: PoseFrame) -> PoseFrame:
        """Check one frame; return it with rejected poses replaced by lost ones.

        A tracked body absent from the frame counts as lost; bodies not in `names` pass
        through unchecked.
        """
        n = len(self.names)
        p = np.full((n, 3), np.nan)
        q = np.full((n, 4), np.nan)
        v = np.zeros(n, dtype=bool)
        for i, name in enumerate(self.names):
            pose = frame.bodies.get(name)
            if pose is not None and pose.valid:
                p[i] = pose.position
                q[i] = pose.quaternion
                v[i] = True
        accepted = self.check(frame.t, p, q, v)
        rejected = np.flatnonzero(v & ~accepted)
        if rejected.size == 0:
            return frame
        bodies = dict(frame.bodies)
        for i in rejected:
            bodies[self.names[i]] = lost_pose(frame.bodies[self.names[i]].name)
        return PoseFrame(t=frame.t, bodies=bodies, frame_number=frame.frame_number)

    def ages(self, now: float) -> np.ndarray:
        """(n,) seconds since each body's last accepted pose (inf if none)."""
        return now - self._last_t

    def rates(self, now: float) -> np.ndarray:
        """(n,) accepted poses per second over the last `rate_window` seconds before `now`."""
        recent = (self._times > now - self.rate_window) & (self._times <= now)
        return recent.sum(axis=1) / self.rate_window

    def status(self, now: float) -> dict[str, BodyHealth]:
        """Per-body age, rate and counters at time `now` (same clock as the frames' t)."""
        ages, rates = self.ages(now), self.rates(now)
        return {
            name: BodyHealth(
                name=name,
                age=float(ages[i]),
                rate=float(rates[i]),
                accepted=int(self.accepted[i]),
                lost=int(self.lost[i]),
                rejected_speed=int(self.rejected_speed[i]),
                rejected_nan=int(self.rejected_nan[i]),
                rejected_quat=int(self.rejected_quat[i]),
            )
            for i, name in enumerate(self.names)
        }
