"""The formation step's vehicle commands, for the whole swarm in one compiled call.

From the law's commands (each follower's own frame, eq. 18) and the mocap poses to the velocity
setpoint of every vehicle in its command frame (`Fleet.command_frames`: LOCAL_NED on MAVLink):

* followers: the law's command u_i is already in the follower's frame Q_i = M_i^T; a 2D formation's
  law is planar, so its vertical component is replaced by a separate altitude loop
  (v_z = k_alt (h - z) along the frame's vertical axis: -k_alt (h - z) in NED), then v_world = M_i^T cmd;
* leaders: PI tracking of their planned trajectory on mocap, v = v* + g e + g^2/2 * I (section 4's
  common velocity v* as feed-forward), with the integral I held (no windup) while the command would
  be clipped, while the error is large, or while the vehicle brakes;
* every vehicle: the speed limits (horizontal norm, vertical magnitude) in the world, then
  v_ned = M_i v_world.

One numba kernel instead of ~25 small numpy calls: on a CPU that wakes for each 120 Hz frame those
calls cost several microseconds each, and this runs between a frame's arrival and its setpoints.
:func:`track` and :func:`clip_world` are the same PI and limits for one vehicle (the flight to the
start positions, a brake's hold), so the formation step and those share one implementation.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


#: m: the PI trackers (leaders, start positions, holds) integrate only within this distance of their target
#: (integral separation); the daemon and the quadrotor sweep model both use it
INTEG_RADIUS = 0.25


@njit(cache=True)
def _clip_world(v, vmax_h, vmax_v):
    h = math.hypot(v[0], v[1])
    s = min(1.0, vmax_h / max(h, 1e-12))
    v[0] *= s
    v[1] *= s
    v[2] = min(max(v[2], -vmax_v), vmax_v)


@njit(cache=True)
def _pi_track(target, pos, v_ff, integ, gain, step, integ_radius, vmax_h, vmax_v, hold_integral, out):
    """PI on a world target: out = v_ff + g e + g^2/2 I (unclipped). The integral I (3,) grows by e * step
    only while the command is within the speed limits (it will not be clipped), the error is small (the
    integral is for the steady offset a disturbance leaves, not for the approach) and not held."""
    half_g2 = 0.5 * gain * gain
    e0, e1, e2 = target[0] - pos[0], target[1] - pos[1], target[2] - pos[2]
    out[0] = v_ff[0] + gain * e0 + half_g2 * integ[0]
    out[1] = v_ff[1] + gain * e1 + half_g2 * integ[1]
    out[2] = v_ff[2] + gain * e2 + half_g2 * integ[2]
    if (not hold_integral and math.hypot(out[0], out[1]) <= vmax_h and abs(out[2]) <= vmax_v
            and math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) < integ_radius):
        integ[0] = min(max(integ[0] + e0 * step, -0.5), 0.5)
        integ[1] = min(max(integ[1] + e1 * step, -0.5), 0.5)
        integ[2] = min(max(integ[2] + e2 * step, -0.5), 0.5)


@njit(cache=True)
def _clip_rows(v, vmax_h, vmax_v):
    for k in range(v.shape[0]):
        _clip_world(v[k], vmax_h, vmax_v)


def clip_world(v_world, vmax_h: float, vmax_v: float) -> np.ndarray:
    """The speed limits on world velocities (3,) or stacked (k, 3): horizontal norm <= vmax_h (direction
    kept), |vertical| <= vmax_v. Returns a new array."""
    out = np.array(v_world, dtype=np.float64)
    _clip_rows(out.reshape(-1, 3), float(vmax_h), float(vmax_v))
    return out


def track(target, pos, v_ff, integ, gain: float, step: float, integ_radius: float, vmax_h: float,
          vmax_v: float) -> np.ndarray:
    """One vehicle's PI tracking of a world target (the start positions, a brake's hold): the world
    velocity command (unclipped); ``integ`` (3,) is its integral, updated in place (see _pi_track)."""
    out = np.empty(3)
    c = np.ascontiguousarray  # one array layout: a new one would compile a new version mid-flight
    _pi_track(c(target, np.float64), c(pos, np.float64), c(v_ff, np.float64), integ,
              float(gain), float(step), float(integ_radius), float(vmax_h), float(vmax_v), False, out)
    return out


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
        # the altitude loop along the command frame's vertical axis (M[2, 2] = -1 for NED, +1 for Z-up)
        cmd[2] = Ms[k, 2, 2] * (alt_gain * (alt - pos[k, 2])) if planar else u[r, 2]
        for i in range(3):  # M^T cmd
            vw[i] = Ms[k, 0, i] * cmd[0] + Ms[k, 1, i] * cmd[1] + Ms[k, 2, i] * cmd[2]
        _clip_world(vw, vmax_h, vmax_v)
        for i in range(3):
            out_ned[k, i] = Ms[k, i, 0] * vw[0] + Ms[k, i, 1] * vw[1] + Ms[k, i, 2] * vw[2]
    target = np.empty(3)
    for r in range(leaders.shape[0]):
        k = leaders[r]
        target[0], target[1] = leader_p[k, 0], leader_p[k, 1]
        target[2] = alt if planar else leader_p[k, 2]
        _pi_track(target, pos[k], v_plan, integ[k], gain, step, integ_radius, vmax_h, vmax_v, braking[k], vw)
        _clip_world(vw, vmax_h, vmax_v)
        for i in range(3):
            out_ned[k, i] = Ms[k, i, 0] * vw[0] + Ms[k, i, 1] * vw[1] + Ms[k, i, 2] * vw[2]
    return True


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel now, not on the first mocap frame."""
    n = 3
    Ms = np.tile(np.eye(3), (n, 1, 1))
    integ = np.zeros((n, 3))
    for planar in (True, False):
        formation_setpoints(np.zeros((1, 3)), np.zeros((n, 3)), np.array([2], np.int64), np.array([0, 1], np.int64),
                            Ms, planar, 1.0, 1.0, np.zeros((n, 3)), np.zeros(3), 1.0, integ, np.zeros(n, np.bool_),
                            0.01, 0.25, 1.0, 0.5, np.zeros((n, 3)))
    track(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 1.0, 0.01, 0.25, 1.0, 0.5)
    clip_world(np.zeros(3), 1.0, 0.5)
