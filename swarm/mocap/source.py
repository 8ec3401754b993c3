"""The one pose-source interface of the ground station.

A source yields :class:`PoseFrame` objects. Every pose inside `swarm/` is in the world frame:
Z-up, right-handed, metres, quaternion [w, x, y, z] rotating the rigid body's own axes into the
world. Conversions from a source's native axes and units happen inside the source, never later.

A frame has two representations of the same poses:

* ``frame.bodies``: ``{rigid body name: BodyPose}`` (what file and synthetic sources build);
* stacked arrays (what the live source builds, :meth:`PoseFrame.from_arrays`): ``(k, 3)``
  positions, ``(k, 4)`` quaternions, ``(k,)`` valid for a tuple of k names. Such a frame builds
  its ``bodies`` dict only when someone reads it (once).

:meth:`PoseFrame.arrays` reads either one as stacked arrays in the caller's body order; on a
stacked frame it is three fancy-indexing operations with a cached index.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Protocol, Sequence, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class BodyPose:
    name: str
    position: np.ndarray  # (3,) metres, world frame Z-up
    quaternion: np.ndarray  # (4,) [w, x, y, z], body -> world
    valid: bool = True  # False: tracking lost this frame; position/quaternion are NaN


Stack = tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class PoseFrame:
    """One mocap frame. `t` is seconds, monotonic within its source.

    Build it from a dict (``PoseFrame(t, {name: BodyPose}, frame_number=..., received=...)``) or
    from stacked arrays (:meth:`from_arrays`); read it either way (``bodies`` or :meth:`arrays`).
    Equality, ``repr`` and ``dataclasses.replace`` go through ``bodies`` as they always did.
    """

    t: float
    bodies: dict[str, BodyPose] = field(default_factory=dict)
    frame_number: int | None = None
    received: float | None = None  # time.perf_counter() when this process received it (live sources)

    # (names, positions, quaternions, valid) of a stacked frame; a class attribute, not a field
    _stack = None

    @classmethod
    def from_arrays(
        cls,
        t: float,
        names: Sequence[str],
        positions: np.ndarray,
        quaternions: np.ndarray,
        valid: np.ndarray,
        frame_number: int | None = None,
        received: float | None = None,
    ) -> "PoseFrame":
        """A frame over stacked poses: ``positions`` (k, 3), ``quaternions`` (k, 4), ``valid``
        (k,) bool, row i being the body ``names[i]`` (unique names; pass the same tuple every
        frame and nothing is copied or re-indexed).

        The frame takes the arrays over and makes them read-only (do not reuse their buffers).
        Rows with ``valid`` False come out NaN (position and quaternion), whatever they held;
        rows marked valid are kept as given (the health monitor rejects a NaN there).
        """
        names = tuple(names)
        pos = np.asarray(positions, dtype=float)
        quat = np.asarray(quaternions, dtype=float)
        ok = np.asarray(valid, dtype=bool)
        k = len(names)
        if pos.shape != (k, 3) or quat.shape != (k, 4) or ok.shape != (k,):
            raise ValueError(f"PoseFrame.from_arrays: {k} names need positions ({k}, 3), quaternions "
                             f"({k}, 4) and valid ({k},); got {pos.shape}, {quat.shape}, {ok.shape}")
        if np.count_nonzero(ok) != k:  # (cheaper than ok.all() on small arrays)
            keep = ok[:, None]
            pos = np.where(keep, pos, np.nan)
            quat = np.where(keep, quat, np.nan)
        return cls._of_stack(t, names, pos, quat, ok, frame_number, received)

    @classmethod
    def _of_stack(cls, t: float, names: tuple[str, ...], pos: np.ndarray, quat: np.ndarray,
                  ok: np.ndarray, frame_number: int | None = None,
                  received: float | None = None) -> "PoseFrame":
        """:meth:`from_arrays` without its checks, for a source (in this package) whose arrays
        already are float (k, 3), (k, 4), bool (k,), NaN in every invalid row, with `names` a
        tuple: a live source at 120-360 Hz skips five numpy calls per frame this way."""
        pos.setflags(write=False)
        quat.setflags(write=False)
        ok.setflags(write=False)
        frame = object.__new__(cls)
        set_ = object.__setattr__
        set_(frame, "t", t)
        set_(frame, "frame_number", frame_number)
        set_(frame, "received", received)
        set_(frame, "_stack", (names, pos, quat, ok))
        return frame  # no "bodies" attribute yet: __getattr__ builds it on first access

    def __getattr__(self, name: str):
        # only called for attributes that are not set: "bodies" of a stacked frame, built once
        if name == "bodies":
            stack = self.__dict__.get("_stack")
            if stack is not None:
                bodies = _bodies_of(stack)
                object.__setattr__(self, "bodies", bodies)
                return bodies
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def stacked(self) -> bool:
        """True for a frame built by :meth:`from_arrays`."""
        return self._stack is not None

    def arrays(self, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The poses of `names`, in that order: positions (n, 3), quaternions (n, 4), valid (n,).

        A body that is lost this frame, or that the frame does not carry, has ``valid`` False and
        NaN position and quaternion (as in ``bodies``: never zeros, never a made-up identity).
        The arrays are new (the caller may modify them). On a stacked frame this is pure fancy
        indexing with an index cached per (frame names, `names`); passing `names` as the same
        tuple every frame is the fastest path (a list is converted to a tuple each call).
        (``take`` along axis 0: the same rows as ``pos[idx]``, at about half its cost.)
        """
        stack = self._stack
        if stack is None:
            return _arrays_of_bodies(self.bodies, names)
        frame_names, pos, quat, ok = stack
        if not frame_names:
            return _arrays_of_bodies({}, names)
        if type(names) is tuple:
            idx, missing = _index(frame_names, names)
        else:  # a fresh tuple each call: only its content can match
            idx, missing = _index(frame_names, tuple(names), by_id=False)
        p, q, v = pos.take(idx, axis=0), quat.take(idx, axis=0), ok.take(idx)
        if missing is not None:
            p[missing] = np.nan
            q[missing] = np.nan
            v[missing] = False
        return p, q, v


def _bodies_of(stack: Stack) -> dict[str, BodyPose]:
    """The ``bodies`` dict of a stacked frame (rows are views of its read-only arrays)."""
    names, pos, quat, ok = stack
    return {name: BodyPose(name, pos[i], quat[i], bool(ok[i])) for i, name in enumerate(names)}


def _arrays_of_bodies(bodies: dict[str, BodyPose],
                      names: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`PoseFrame.arrays` of a dict frame: one loop over `names`."""
    n = len(names)
    pos = np.full((n, 3), np.nan)
    quat = np.full((n, 4), np.nan)
    valid = np.zeros(n, dtype=bool)
    get = bodies.get
    for i, name in enumerate(names):
        b = get(name)
        if b is not None and b.valid:
            pos[i], quat[i], valid[i] = b.position, b.quaternion, True
    return pos, quat, valid


# (frame names, requested names) -> (row index (n,), rows the frame does not carry (n,) or None).
# Looked up first by the two tuples' ids (the entry holds both tuples, so the ids stay theirs),
# then by content. Cleared when it grows past _CACHE_MAX (a source changing its names every
# frame would otherwise grow it without bound).
_BY_ID: dict[tuple[int, int], tuple[tuple[str, ...], tuple[str, ...], np.ndarray, np.ndarray | None]] = {}
_BY_CONTENT: dict[tuple[tuple[str, ...], tuple[str, ...]], tuple[np.ndarray, np.ndarray | None]] = {}
_CACHE_MAX = 256


def _index(frame_names: tuple[str, ...], names: tuple[str, ...],
           by_id: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Row of each of `names` in `frame_names` (0 where missing, flagged in the mask). With
    `by_id` False the identity cache is neither read nor filled (`names` is a throwaway tuple)."""
    if by_id:
        hit = _BY_ID.get((id(frame_names), id(names)))
        if hit is not None and hit[0] is frame_names and hit[1] is names:
            return hit[2], hit[3]
    entry = _BY_CONTENT.get((frame_names, names))
    if entry is None:
        row = {name: i for i, name in enumerate(frame_names)}
        idx = np.array([row.get(name, -1) for name in names], dtype=np.intp)
        missing = idx < 0
        idx[missing] = 0
        entry = (idx, missing if missing.any() else None)
        if len(_BY_CONTENT) >= _CACHE_MAX:
            _BY_CONTENT.clear()
        _BY_CONTENT[(frame_names, names)] = entry
    if by_id:
        if len(_BY_ID) >= _CACHE_MAX:
            _BY_ID.clear()
        _BY_ID[(id(frame_names), id(names))] = (frame_names, names, *entry)
    return entry


class PoseSource(Protocol):
    """Anything that yields pose frames in time order; `close()` releases sockets/files."""

    def __iter__(self) -> Iterator[PoseFrame]: ...

    def close(self) -> None: ...


@runtime_checkable
class LivePoseSource(Protocol):
    """A live source in the daemon's event loop (swarm/mocap/registry.py opens one by ``mocap.type``):
    ``fileno()`` readable when a frame may be waiting (None: poll anyway), ``poll()`` every frame waiting,
    oldest first, without blocking (each stamped ``received`` in ``time.perf_counter`` at its arrival),
    ``maintain()`` once a second (keep-alives, reconnects), ``close()``."""

    def fileno(self) -> int | None: ...

    def poll(self) -> list[PoseFrame]: ...

    def maintain(self) -> None: ...

    def close(self) -> None: ...
