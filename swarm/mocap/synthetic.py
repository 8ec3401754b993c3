"""In-process pose source: frames built from arrays, for unit tests and simulations.

Everything given here is already in the world frame (Z-up, metres, [w, x, y, z]); no
conversion happens. A pose with any NaN, or marked invalid, becomes a lost pose
(valid=False, NaN position and quaternion), never a zero.
"""

from __future__ import annotations

from typing import Iterable, Iterator, Mapping

import numpy as np

from swarm.mocap.source import BodyPose, PoseFrame

_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def lost_pose(name: str) -> BodyPose:
    """The pose of a body that is not tracked this frame."""
    return BodyPose(name=name, position=_NAN3.copy(), quaternion=_NAN4.copy(), valid=False)


def frames_from_arrays(
    times: np.ndarray,
    positions: Mapping[str, np.ndarray],
    quaternions: Mapping[str, np.ndarray] | None = None,
    valid: Mapping[str, np.ndarray] | None = None,
    frame_numbers: np.ndarray | None = None,
) -> Iterator[PoseFrame]:
    """Yield one :class:`PoseFrame` per entry of `times` (s).

    positions[name]: (n, 3) metres; quaternions[name]: (n, 4) [w, x, y, z] (identity if the
    body is missing from `quaternions`); valid[name]: (n,) bool (default: all finite).
    Poses with a NaN, or valid False, come out lost.
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    n = t.shape[0]
    names = list(positions)
    pos: dict[str, np.ndarray] = {}
    quat: dict[str, np.ndarray] = {}
    ok: dict[str, np.ndarray] = {}
    for name in names:
        p = np.asarray(positions[name], dtype=float).reshape(n, 3)
        if quaternions is not None and name in quaternions:
            q = np.asarray(quaternions[name], dtype=float).reshape(n, 4)
        else:
            q = np.broadcast_to(_IDENTITY, (n, 4))
        v = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
        if valid is not None and name in valid:
            v = v & np.asarray(valid[name], dtype=bool).reshape(n)
        pos[name], quat[name], ok[name] = p, q, v
    fn = None if frame_numbers is None else np.asarray(frame_numbers).reshape(n)
    for k in range(n):
        bodies = {}
        for name in names:
            if ok[name][k]:
                bodies[name] = BodyPose(name=name, position=pos[name][k].copy(), quaternion=quat[name][k].copy())
            else:
                bodies[name] = lost_pose(name)
        yield PoseFrame(t=float(t[k]), bodies=bodies, frame_number=None if fn is None else int(fn[k]))


class SyntheticSource:
    """A :class:`~swarm.mocap.source.PoseSource` replaying frames held in memory.

    `SyntheticSource(frames)` takes any iterable of PoseFrame (materialised once, so the
    source can be iterated again); :meth:`from_arrays` builds the frames from arrays.
    """

    def __init__(self, frames: Iterable[PoseFrame]) -> None:
        self.frames = list(frames)
        self.closed = False
        times = [f.t for f in self.frames]
        if any(b < a for a, b in zip(times, times[1:])):
            raise ValueError("SyntheticSource frames must be in time order")

    @classmethod
    def from_arrays(
        cls,
        times: np.ndarray,
        positions: Mapping[str, np.ndarray],
        quaternions: Mapping[str, np.ndarray] | None = None,
        valid: Mapping[str, np.ndarray] | None = None,
        frame_numbers: np.ndarray | None = None,
    ) -> "SyntheticSource":
        """Source of :func:`frames_from_arrays` (same arguments)."""
        return cls(frames_from_arrays(times, positions, quaternions, valid, frame_numbers))

    def __iter__(self) -> Iterator[PoseFrame]:
        for frame in self.frames:
            if self.closed:
                return
            yield frame

    def __len__(self) -> int:
        return len(self.frames)

    def close(self) -> None:
        """Stop any iteration in progress; nothing to release."""
        self.closed = True
