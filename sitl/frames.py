"""The vehicles' own frames: world Z-up <-> each vehicle's LOCAL_NED frame and FRD body axes.

World: Z-up, x east, y north (ENU), metres.  A vehicle's local NED frame has its origin where the
vehicle started and is the world frame rotated about the vertical by the vehicle's heading offset
``h`` (what a compass or mocap-yaw error does to a real vehicle's EKF frame):
``p_ned = M (p_world - origin)`` with ``M = F Rz(-h)`` and ``F`` the ENU -> NED axis swap.  Body
axes: the simulator's FLU body (x forward, y left, z up) is FRD ``= FLU diag(1, -1, -1)``.
Everything here is vectorised over vehicles (leading axis n).
"""
from __future__ import annotations

import numpy as np

F_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_FRD = np.diag([1.0, -1.0, -1.0])


def rot_z(angle: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about +z by ``angle`` (rad)."""
    a = np.asarray(angle, float).reshape(-1)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros((a.size, 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def world_to_ned(heading_offset: np.ndarray) -> np.ndarray:
    """(n, 3, 3) ``M`` with ``v_ned = M v_world``."""
    return F_ENU_NED @ rot_z(-np.asarray(heading_offset, float))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of quaternions [w, x, y, z] (n, 4)."""
    q = np.asarray(q, float).reshape(-1, 4)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def attitude_ned(quat_world_flu: np.ndarray, m_world_ned: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation FRD body -> local NED: ``M R_world<-flu diag(1,-1,-1)``."""
    return m_world_ned @ quat_to_matrix(quat_world_flu) @ FLU_FRD


def euler_zyx(r: np.ndarray) -> np.ndarray:
    """(n, 3) roll, pitch, yaw (rad) of (n, 3, 3) rotations body -> NED (aerospace ZYX)."""
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    pitch = -np.arcsin(np.clip(r[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    return np.stack([roll, pitch, yaw], axis=1)


def yaw_world_from_ned(yaw_ned: float, heading_offset: float) -> float:
    """World yaw (CCW from +x) of a heading ``yaw_ned`` (CW from the local frame's north)."""
    return heading_offset + np.pi / 2 - yaw_ned


def yaw_ned_from_world(yaw_world: float, heading_offset: float) -> float:
    return wrap_pi(heading_offset + np.pi / 2 - yaw_world)


def wrap_pi(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
