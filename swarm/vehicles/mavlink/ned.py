"""The MAVLink boundary of the ground station: world Z-up <-> each vehicle's own LOCAL_NED frame.

World: Z-up, metres (x, y horizontal).  A vehicle's LOCAL_NED frame is fixed (its EKF frame, the
paper's Q_i for a follower) and differs from the world by a rotation about the vertical, the
*heading offset* ``h``, composed with the Z-up -> NED axis swap F: ``v_ned = M v_world`` with
``M = F Rz(-h)``; the follower's local frame for the law is ``Q = M^T`` (local -> world).  Yaw:
``yaw_ned = h + pi/2 - yaw_world``, so ``h`` is measured from a vehicle's reported NED yaw and its
rigid body's world yaw.  Conversions to NED happen here and nowhere else in `swarm/`.
"""
from __future__ import annotations

import math

import numpy as np

from swarm.core.rotations import matrix_to_quat, quat_to_matrix, yaw_of_quat

F_ZUP_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_FRD = np.diag([1.0, -1.0, -1.0])


def wrap(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_to_ned(h: float) -> np.ndarray:
    """M (3, 3): v_ned = M v_world for heading offset h (rad)."""
    return F_ZUP_NED @ rz(-h)


def local_frame_quat(h: float) -> np.ndarray:
    """Q_i as a quaternion [w, x, y, z] (local NED -> world) for heading offset h."""
    return matrix_to_quat(world_to_ned(h).T)


def heading_offset(yaw_ned: float, yaw_world: float) -> float:
    """h from a vehicle's own NED yaw and its body's world yaw (both rad)."""
    return float(wrap(yaw_ned + yaw_world - math.pi / 2))


def yaw_world_of_ned(yaw_ned, h):
    """World yaw(s) (rad) of NED yaw(s) through heading offset(s) h: yaw_world = h + pi/2 - yaw_ned."""
    return wrap(np.asarray(h, float) + math.pi / 2 - np.asarray(yaw_ned, float))


def yaw_world_of_quat(q: np.ndarray) -> float:
    """World yaw (rad, counter-clockwise from +x) of a body quaternion [w, x, y, z] (FLU body):
    swarm.core.rotations.yaw_of_quat, the one implementation, as a float."""
    return float(yaw_of_quat(q))


def attitude_ned(q_world_flu: np.ndarray, h: float) -> tuple[np.ndarray, tuple[float, float, float]]:
    """A body pose's attitude in a vehicle's NED frame: quaternion FRD -> NED and (roll, pitch, yaw)."""
    r = world_to_ned(h) @ quat_to_matrix(np.asarray(q_world_flu, float)) @ FLU_FRD
    roll = math.atan2(r[2, 1], r[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    yaw = math.atan2(r[1, 0], r[0, 0])
    return matrix_to_quat(r), (roll, pitch, yaw)


class LocalNedFrames:
    """The `Fleet` frame methods of a vehicle flying in its own LOCAL_NED frame (ArduCopter's EKF frame),
    from the fleet's stacked ``attitude`` (roll, pitch, yaw in that frame, rad)."""

    attitude: np.ndarray

    def heading_offset(self, k: int, quat_world: np.ndarray) -> float | None:
        yaw = self.attitude[k, 2]
        if not math.isfinite(yaw):
            return None
        return heading_offset(float(yaw), yaw_world_of_quat(quat_world))

    def tilt_disagreement_deg(self, k: int, quat_world: np.ndarray, h: float) -> float:
        _, (roll_m, pitch_m, _) = attitude_ned(quat_world, h)
        roll, pitch = self.attitude[k, 0], self.attitude[k, 1]
        return math.degrees(max(abs(roll_m - roll), abs(pitch_m - pitch)))

    def heading_world(self, h: np.ndarray) -> np.ndarray:
        """(n,) each vehicle's reported heading as a world yaw through its offset h (NaN: not reported)."""
        return yaw_world_of_ned(self.attitude[:, 2], h)

    def command_frames(self, h: np.ndarray) -> np.ndarray:
        return np.stack([world_to_ned(float(x)) for x in np.asarray(h, float).reshape(-1)])
