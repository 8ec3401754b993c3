"""The daemon's safety geometry as pure functions over stacked arrays (no I/O, no state): which bodies
count as lost, who brakes, the geofence, the closest pair, the heading disagreement. The daemon
(`swarm/daemon.py`, `_check_mocap` / `_check_headings`) turns their answers into brakes, warnings and
Abort (land all); docs/daemon.md "Failsafes" lists what each one triggers.
"""
from __future__ import annotations

import math


import numpy as np

from swarm.core.rotations import yaw_of_quat


def wrap_angle(a):
    """Angle(s) (rad) wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def circular_mean(angles) -> float:
    """The mean direction (rad) of angles."""
    a = np.asarray(angles, dtype=float)
    return float(math.atan2(np.sin(a).mean(), np.cos(a).mean()))


def brake_mask(lost: np.ndarray, sees: np.ndarray, steering: bool, observers: bool) -> np.ndarray:
    """(n,) bool: who brakes. A lost body's vehicle, while the daemon steers by velocity (``steering``),
    and, in the formation phase (``observers``), every follower that senses a lost body (``sees[i, j]``:
    follower i senses j), since its bearing to it is gone."""
    brake = lost & steering
    if observers and lost.any():
        brake |= (sees & lost[None, :]).any(axis=1)
    return brake


def fence_breaches(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Indices of the known positions ``p`` (n, 3) outside the box [lo, hi] (world, m)."""
    return np.flatnonzero(np.any((p < lo) | (p > hi), axis=1) & known)


def closest_pair(p: np.ndarray) -> tuple[int, int, float]:
    """The two closest of the positions ``p`` (n, 3) that are known (NaN rows ignored): (i, j, distance);
    distance inf when fewer than two are known."""
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=2)
    np.fill_diagonal(d2, np.inf)
    d2[~np.isfinite(d2)] = np.inf
    k = int(np.argmin(d2))
    i, j = divmod(k, len(p))
    return i, j, float(np.sqrt(d2.flat[k]))


def heading_disagreement_deg(yaw_reported_world: np.ndarray, quat_world: np.ndarray) -> np.ndarray:
    """(n,) degrees between each vehicle's own heading, as a world yaw (the fleet converts it through
    its fixed heading offset: `Fleet.heading_world`), and its rigid body's world yaw; NaN where a yaw is
    unknown."""
    d = np.asarray(yaw_reported_world, float) - yaw_of_quat(np.asarray(quat_world, float))
    return np.degrees(np.abs(wrap_angle(d)))
