"""Mocap health: per-body pose age, measured rate, and rejection of implausible poses.

Runs on every mocap frame in the ground station (120 Hz, up to ~100 bodies), before the law, so
:meth:`MocapHealth.check` is one compiled loop over the bodies (:func:`_check_frame`, numba,
compiled or loaded from numba's cache in the constructor, never on the first frame) that updates
the monitor's preallocated state in place; :meth:`MocapHealth.update` is the PoseFrame wrapper.

A pose the source reports as valid is rejected (and handed on as lost: valid=False, NaN) if
  * it holds a NaN or inf (position or quaternion)                       -> `rejected_nan`
  * its quaternion norm is off 1 by more than `quat_tol`                  -> `rejected_quat`
  * reaching it from the body's last accepted pose needs a speed above
    `max_speed` (m/s): |p - p_last| / (t - t_last) > max_speed           -> `rejected_speed`
    (a marker swap or a ghost). If `relock_frames` consecutive speed rejections agree with
    each other (each within `max_speed` of the previous one), the body is re-locked on the
    new track: the last of them is accepted and becomes the reference. None disables that.
The first valid pose of a body is accepted (nothing to compare with). A step with t <= t_last
(a repeated or backwards timestamp) is an infinite speed unless the position is the same.
A body the source reports lost counts in `lost` and in nothing else.

Times are the frames' `t` (seconds); `status(now)` needs `now` on the same clock.

Cost of check(), us per call, median (benchmarks/bench_mocap_health.py; warm: back to back, cold:
an 8 ms sleep before each call, as a 120 Hz frame finds an idle CPU; a shared 2-core VM, cold
medians moved by about 2x between runs; docs/mocap.md, "Mocap health")::

                         20 bodies        100 bodies
                        warm    cold      warm    cold
    numpy (before)      36.5   122        45.6   130
    this kernel          1.0    11.3       1.5    13.3
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numba
import numpy as np

from swarm.mocap.source import PoseFrame
from swarm.mocap.synthetic import lost_pose

# columns of the float state `_fs` (n, 8 + rate_capacity); from _TIMES on, the ring of accepted times
_LAST_P, _LAST_T, _CAND_P, _CAND_T, _TIMES = 0, 3, 4, 7, 8
# rows of the int state `_is` (7, n)
_CAND_N, _HEAD, _ACCEPTED, _LOST, _REJ_SPEED, _REJ_NAN, _REJ_QUAT = range(7)
_I_ROWS = 7
# entries of the parameters `_par` (3,)
_MAX_SPEED, _QUAT_TOL, _RELOCK = 0, 1, 2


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


# ---------------------------------------------------------------- numba kernel
@numba.njit(cache=True)
def _speed(t, p, i, fs, col_p, col_t):  # pragma: no cover - compiled
    """Speed (m/s) from the reference pose in columns `col_p` (3), `col_t` of `fs[i]` to `p[i]` at
    `t`: |p - ref_p| / (t - ref_t); for t - ref_t <= 0, inf if the position moved else 0; 0 when
    there is no reference (ref_t not finite). The sum of squares runs in the order numpy's
    ``norm(axis=1)`` sums a short row, (x² + y²) + z², so the speed is the numpy version's to
    the bit (tested)."""
    dx = p[i, 0] - fs[i, col_p]
    dy = p[i, 1] - fs[i, col_p + 1]
    dz = p[i, 2] - fs[i, col_p + 2]
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    ref_t = fs[i, col_t]
    if not math.isfinite(ref_t):
        return 0.0
    dt = t - ref_t
    if dt > 0.0:
        return dist / dt
    if dist > 0.0:
        return math.inf
    return 0.0


@numba.njit(cache=True)
def _finite_row(a, i):  # pragma: no cover - compiled
    """True when every number in row i of `a` is finite."""
    for j in range(a.shape[1]):
        if not math.isfinite(a[i, j]):
            return False
    return True


@numba.njit(cache=True)
def _check_frame(t, p, q, v, fs, ist, out, par):  # pragma: no cover - compiled
    """One frame for all n bodies, in place: p (n, 3), q (n, 4), v (n,) bool in; the state
    `fs` (n, 8 + capacity) float (last accepted position and time, relock candidate position and
    time, ring of accepted times) and `ist` (7, n) int (candidate count, ring head, the five
    counters) updated; `out` (n,) gets the accepted mask. `par`: max_speed, quat_tol,
    relock_frames (0: no relock). ValueError if the shapes do not fit the state (the caller's
    arrays are not bounds-checked otherwise). As few arguments as possible: each array costs the
    dispatcher about half a microsecond on a cold CPU."""
    n = fs.shape[0]
    if (p.shape[0] != n or p.shape[1] != 3 or q.shape[0] != n or q.shape[1] != 4 or v.shape[0] != n
            or out.shape[0] != n or ist.shape[0] != _I_ROWS or ist.shape[1] != n
            or fs.shape[1] <= _TIMES or par.shape[0] != 3):
        raise ValueError("MocapHealth.check: positions (n, 3), quaternions (n, 4) and valid (n,) "
                         "are needed, n the number of names")
    max_speed = par[_MAX_SPEED]
    quat_tol = par[_QUAT_TOL]
    relock = par[_RELOCK]
    cap = fs.shape[1] - _TIMES
    for i in range(n):
        out[i] = False
        if not v[i]:
            ist[_LOST, i] += 1
            continue
        if not (_finite_row(p, i) and _finite_row(q, i)):
            ist[_REJ_NAN, i] += 1
            continue
        norm = math.sqrt(q[i, 0] * q[i, 0] + q[i, 1] * q[i, 1] + q[i, 2] * q[i, 2] + q[i, 3] * q[i, 3])
        if abs(norm - 1.0) > quat_tol:
            ist[_REJ_QUAT, i] += 1
            continue
        if _speed(t, p, i, fs, _LAST_P, _LAST_T) > max_speed:
            if relock <= 0.0:
                ist[_REJ_SPEED, i] += 1
                continue
            if ist[_CAND_N, i] > 0 and _speed(t, p, i, fs, _CAND_P, _CAND_T) <= max_speed:
                ist[_CAND_N, i] += 1  # agrees with the previous candidate
            else:
                ist[_CAND_N, i] = 1
            for j in range(3):
                fs[i, _CAND_P + j] = p[i, j]
            fs[i, _CAND_T] = t
            if ist[_CAND_N, i] < relock:
                ist[_REJ_SPEED, i] += 1
                continue
        # accepted (plausible, or the relock_frames-th agreeing candidate)
        for j in range(3):
            fs[i, _LAST_P + j] = p[i, j]
        fs[i, _LAST_T] = t
        ist[_CAND_N, i] = 0
        fs[i, _TIMES + ist[_HEAD, i]] = t
        ist[_HEAD, i] = (ist[_HEAD, i] + 1) % cap
        ist[_ACCEPTED, i] += 1
        out[i] = True


# ---------------------------------------------------------------- monitor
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
        if rate_capacity < 1:
            raise ValueError("rate_capacity must be >= 1")
        self.names = list(names)
        self.index = {name: i for i, name in enumerate(self.names)}
        if len(self.index) != len(self.names):
            raise ValueError("MocapHealth body names must be unique")
        self._par = np.zeros(3)  # the kernel's parameters, behind the properties below
        self.max_speed = max_speed
        self.quat_tol = quat_tol
        self.relock_frames = relock_frames
        self.rate_window = float(rate_window)
        n = len(self.names)
        self._fs, self._is, self._out = _new_state(n, int(rate_capacity))
        fs, ist = self._fs, self._is
        self._last_p, self._last_t = fs[:, _LAST_P:_LAST_P + 3], fs[:, _LAST_T]
        self._cand_p, self._cand_t = fs[:, _CAND_P:_CAND_P + 3], fs[:, _CAND_T]
        self._times = fs[:, _TIMES:]
        self._cand_count, self._head = ist[_CAND_N], ist[_HEAD]
        self.accepted, self.lost = ist[_ACCEPTED], ist[_LOST]
        self.rejected_speed, self.rejected_nan, self.rejected_quat = ist[_REJ_SPEED], ist[_REJ_NAN], ist[_REJ_QUAT]
        self.last_mask = self._out  # accepted mask of the latest frame (the array check() returns)
        _warm_up()

    @property
    def max_speed(self) -> float:
        """m/s; a faster step from the last accepted pose is rejected (settable)."""
        return float(self._par[_MAX_SPEED])

    @max_speed.setter
    def max_speed(self, value: float) -> None:
        if not value > 0:
            raise ValueError("max_speed must be positive")
        self._par[_MAX_SPEED] = value

    @property
    def quat_tol(self) -> float:
        """Largest accepted | |q| - 1 | (settable)."""
        return float(self._par[_QUAT_TOL])

    @quat_tol.setter
    def quat_tol(self, value: float) -> None:
        if not value > 0:
            raise ValueError("quat_tol must be positive")
        self._par[_QUAT_TOL] = value

    @property
    def relock_frames(self) -> int | None:
        """Agreeing speed rejections that re-lock a body on a new track; None: never (settable)."""
        k = int(self._par[_RELOCK])
        return k if k > 0 else None

    @relock_frames.setter
    def relock_frames(self, value: int | None) -> None:
        if value is not None and value < 1:
            raise ValueError("relock_frames must be >= 1 or None")
        self._par[_RELOCK] = 0 if value is None else int(value)

    def check(self, t: float, positions: np.ndarray, quaternions: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """One frame for all bodies (rows in `names` order); returns the accepted mask (n,) bool.

        The mask is the monitor's own array (also `last_mask`), overwritten by the next call:
        use it right away or copy it. float64 (n, 3), (n, 4) and bool (n,) arrays, C-contiguous
        and writeable (what ``PoseFrame.arrays`` returns), go to the kernel as they are, with no
        check in Python (the kernel has one compiled signature and checks the shapes); anything
        else (other dtypes, views, read-only arrays, lists, flat rows) is refused by the
        dispatcher with a TypeError and then converted here, a copy each call.
        """
        try:
            _check_frame(t, positions, quaternions, valid, self._fs, self._is, self._out, self._par)
        except TypeError:  # not the compiled types: convert once, and go again
            n = len(self.names)
            _check_frame(float(t), _converted(positions, float, (n, 3)), _converted(quaternions, float, (n, 4)),
                         _converted(valid, bool, (n,)), self._fs, self._is, self._out, self._par)
        return self._out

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


def _new_state(n: int, capacity: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fresh kernel state for n bodies: float state (no pose, times -inf, an empty ring of
    accepted times), int state (zeros), accepted mask (False); C-contiguous, as the kernel's one
    compiled signature needs."""
    fs = np.full((n, _TIMES + capacity), np.nan)
    fs[:, _LAST_T] = -np.inf
    fs[:, _CAND_T] = -np.inf
    fs[:, _TIMES:] = -np.inf
    return fs, np.zeros((_I_ROWS, n), np.int64), np.zeros(n, bool)


def _warm_up() -> None:
    """Compile (or load from numba's cache) the kernel for the types check() passes, on a
    throwaway one-body state, so the first frame does not pay it; then close the kernel to new
    compilations (other argument types raise TypeError, which check() answers by converting)."""
    if _check_frame.signatures:
        return
    fs, ist, out = _new_state(1, 1)
    p, q, v = np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0, 0.0]]), np.ones(1, bool)
    _check_frame(0.0, p, q, v, fs, ist, out, np.array([1.0, 1e-3, 0.0]))
    _check_frame.disable_compile()


def _converted(a: object, dtype: type, shape: tuple[int, ...]) -> np.ndarray:
    """A C-contiguous, writeable copy of `a` as `dtype` with `shape` (ValueError if it cannot be)."""
    out = np.array(a, dtype=dtype, order="C")
    if out.size != math.prod(shape):
        raise ValueError(f"MocapHealth.check: expected an array of shape {shape}, got {np.shape(a)}")
    return out.reshape(shape)
