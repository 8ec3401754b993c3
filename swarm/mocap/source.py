"""The one pose-source interface of the ground station.

A source yields :class:`PoseFrame` objects. Every pose inside `swarm/` is in the world frame:
Z-up, right-handed, metres, quaternion [w, x, y, z] rotating the rigid body's own axes into the
world. Conversions from a source's native axes and units happen inside the source, never later.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Protocol

import numpy as np


@dataclass(frozen=True)
class BodyPose:
    name: str
    position: np.ndarray  # (3,) metres, world frame Z-up
    quaternion: np.ndarray  # (4,) [w, x, y, z], body -> world
    valid: bool = True  # False: tracking lost this frame; position/quaternion are NaN


@dataclass(frozen=True)
class PoseFrame:
    """One mocap frame. `t` is seconds, monotonic within its source."""

    t: float
    bodies: dict[str, BodyPose] = field(default_factory=dict)
    frame_number: int | None = None
    received: float | None = None  # time.perf_counter() when this process received it (live sources)


class PoseSource(Protocol):
    """Anything that yields pose frames in time order; `close()` releases sockets/files."""

    def __iter__(self) -> Iterator[PoseFrame]: ...

    def close(self) -> None: ...
