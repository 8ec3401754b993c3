"""The formation step's vehicle commands, for the whole swarm in one compiled call.

From the law's commands (each follower's own frame, eq. 18) and the mocap poses to the velocity
setpoint of every vehicle in its own LOCAL_NED frame:

* followers: the law's command u_i is already in the follower's frame Q_i = M_i^T; a 2D formation's
  law is planar, so its vertical component is replaced by a separate altitude loop
  (v_z,ned = -k_alt (h - z)), then v_world = M_i^T cmd;
* leaders: PI tracking of their planned trajectory on mocap, v = v* + g e + g^2/2 * I (section 4's
  common velocity v* as feed-forward), with the integral I held (no windup) while the command would
  be clipped, while the error is large, or while the vehicle brakes;
* every vehicle: the speed limits (horizontal norm, vertical magnitude) in the world, then
  v_ned = M_i v_world.

One numba kernel instead of ~25 small numpy calls: on a CPU that wakes for each 120 Hz frame those
calls cost several microseconds each, and this runs between a frame's arrival and its setpoints.
:func:`formation_setpoints_reference` is the same computation in numpy (for the tests).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _clip_world(v, vmax_h, vmax_v):
    h = math.hypot(v[0], v[1])
    s = min(1.0, vmax_h / max(h, 1e-12))
    v[0] *= s
    v[1] *= s
    v[2] = min(max(v[2], -vmax_v), vmax_v)


@njit(cache=True)
def formation_setpoints(u, pos, followers, leaders, Ms, planar, alt, alt_gain, leader_p, v_plan, gain, integ,
                        braking, step, integ_radius, vmax_h, vmax_v, out_ned):
    """Fill ``out_ned`` (n, 3) with every vehicle's NED velocity setpoint; update the leaders' rows of
    ``integ`` (n, 3) in place. Returns False (and touches nothing) if a law command is not finite.

    u (n_f, 3) law commands in the followers' frames (rows in ``followers`` order); pos (n, 3) world
    poses; Ms (n, 3, 3) world -> NED per vehicle; planar: 2D formation (altitude loop at ``alt`` with
    ``alt_gain``); leader_p (n, 3) the leaders' planned positions; v_plan (3,) their common velocity;
    gain their PI gain; braking (n,) bool; step the integration step (s); vmax_h / vmax_v limits.
    """
    for r in range(u.shape[0]):
        for c in range(3):
            if not math.isfinite(u[r, c]):
                return False
    vw = np.empty(3)
    cmd = np.empty(3)
    for r in range(followers.shape[0]):
        k = followers[r]
        cmd[0] = u[r, 0]
        cmd[1] = u[r, 1]
        cmd[2] = -alt_gain * (alt - pos[k, 2]) if planar else u[r, 2]
        for i in range(3):  # M^T cmd
            vw[i] = Ms[k, 0, i] * cmd[0] + Ms[k, 1, i] * cmd[1] + Ms[k, 2, i] * cmd[2]
        _clip_world(vw, vmax_h, vmax_v)
        for i in range(3):
            out_ned[k, i] = Ms[k, i, 0] * vw[0] + Ms[k, i, 1] * vw[1] + Ms[k, i, 2] * vw[2]
    e = np.empty(3)
    half_g2 = 0.5 * gain * gain
    for r in range(leaders.shape[0]):
        k = leaders[r]
        for i in range(3):
            target = alt if (planar and i == 2) else leader_p[k, i]
            e[i] = target - pos[k, i]
            vw[i] = v_plan[i] + gain * e[i] + half_g2 * integ[k, i]
        grow = (math.hypot(vw[0], vw[1]) <= vmax_h and abs(vw[2]) <= vmax_v
                and math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) < integ_radius and not braking[k])
        if grow:
            for i in range(3):
                integ[k, i] = min(max(integ[k, i] + e[i] * step, -0.5), 0.5)
        _clip_world(vw, vmax_h, vmax_v)
        for i in range(3):
            out_ned[k, i] = Ms[k, i, 0] * vw[0] + Ms[k, i, 1] * vw[1] + Ms[k, i, 2] * vw[2]
    return True


def formation_setpoints_reference(u, pos, followers, leaders, Ms, planar, alt, alt_gain, leader_p, v_plan, gain,
                                  integ, braking, step, integ_radius, vmax_h, vmax_v):
    """The same as :func:`formation_setpoints` in stacked numpy (returns (ned, integ), or None)."""
    if not np.all(np.isfinite(u)):
        return None
    n = pos.shape[0]
    integ = integ.copy()
    vw = np.empty((n, 3))
    cmd = u.copy()
    if planar:
        cmd[:, 2] = -alt_gain * (alt - pos[followers, 2])
    vw[followers] = np.einsum("kji,kj->ki", Ms[followers], cmd)
    target = leader_p[leaders].copy()
    if planar:
        target[:, 2] = alt
    e = target - pos[leaders]
    vl = v_plan + gain * e + 0.5 * gain * gain * integ[leaders]
    grow = ((np.hypot(vl[:, 0], vl[:, 1]) <= vmax_h) & (np.abs(vl[:, 2]) <= vmax_v)
            & (np.linalg.norm(e, axis=1) < integ_radius) & ~braking[leaders])
    integ[leaders] = np.clip(integ[leaders] + np.where(grow[:, None], e, 0.0) * step, -0.5, 0.5)
    vw[leaders] = vl
    h = np.hypot(vw[:, 0], vw[:, 1])
    vw[:, :2] *= np.minimum(1.0, vmax_h / np.maximum(h, 1e-12))[:, None]
    vw[:, 2] = np.clip(vw[:, 2], -vmax_v, vmax_v)
    return np.einsum("kij,kj->ki", Ms, vw), integ


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel now, not on the first mocap frame."""
    n = 3
    Ms = np.tile(np.eye(3), (n, 1, 1))
    integ = np.zeros((n, 3))
    for planar in (True, False):
        formation_setpoints(np.zeros((1, 3)), np.zeros((n, 3)), np.array([2], np.int64), np.array([0, 1], np.int64),
                            Ms, planar, 1.0, 1.0, np.zeros((n, 3)), np.zeros(3), 1.0, integ, np.zeros(n, np.bool_),
                            0.01, 0.25, 1.0, 0.5, np.zeros((n, 3)))
