"""swarm.flight.setpoints: the formation step's vehicle commands in one kernel == the stacked numpy computation
(followers M^T u with the 2D altitude loop, leaders PI with anti-windup, speed limits, M v), and closed
forms for a single vehicle."""
import math

import numpy as np
import pytest

from swarm.vehicles.mavlink import ned
from swarm.flight.setpoints import clip_world, formation_setpoints, track


def formation_setpoints_reference(u, pos, followers, leaders, Ms, planar, alt, alt_gain, leader_p, v_plan, gain,
                                  integ, braking, step, integ_radius, vmax_h, vmax_v):
    """The daemon's former stacked numpy computation of the formation step (returns (ned, integ), or None):
    the independent reference the kernel is checked against."""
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


def _case(rng, n, nl, planar):
    leaders = np.sort(rng.choice(n, nl, replace=False)).astype(np.int64)
    followers = np.array([k for k in range(n) if k not in leaders], dtype=np.int64)
    Ms = np.stack([ned.world_to_ned(h) for h in rng.uniform(-math.pi, math.pi, n)])
    args = dict(u=rng.normal(0, 0.6, (len(followers), 3)), pos=rng.normal(0, 1, (n, 3)), followers=followers,
                leaders=leaders, Ms=Ms, planar=planar, alt=1.2, alt_gain=1.3,
                leader_p=rng.normal(0, 1, (n, 3)) * rng.choice([0.05, 1.0]), v_plan=rng.normal(0, 0.1, 3),
                gain=0.9, integ=rng.uniform(-0.5, 0.5, (n, 3)), braking=rng.random(n) < 0.2,
                step=0.0083, integ_radius=0.25 if rng.random() < 0.5 else 10.0, vmax_h=0.5, vmax_v=0.3)
    if rng.random() < 0.5:  # leaders near their plan: the integrators run
        args["leader_p"][leaders] = args["pos"][leaders] + rng.normal(0, 0.05, (nl, 3))
    return args


@pytest.mark.parametrize("planar", [True, False])
def test_kernel_equals_the_stacked_numpy_computation(planar):
    rng = np.random.default_rng(8)
    grew = 0
    for trial in range(300):
        n = int(rng.integers(3, 40))
        a = _case(rng, n, int(rng.integers(1, 3)), planar)
        want = formation_setpoints_reference(**a)
        integ = a["integ"].copy()
        out = np.full((n, 3), np.nan)
        ok = formation_setpoints(**{**a, "integ": integ}, out_ned=out)
        assert ok
        np.testing.assert_allclose(out, want[0], rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(integ, want[1])
        grew += int(np.any(integ != a["integ"]))
    assert grew > 20  # the anti-windup branch was exercised both ways


def test_non_finite_law_command_is_refused_and_nothing_changes():
    rng = np.random.default_rng(1)
    a = _case(rng, 6, 2, True)
    a["u"][1, 0] = np.nan
    integ, out = a["integ"].copy(), np.zeros((6, 3))
    assert not formation_setpoints(**{**a, "integ": integ}, out_ned=out)
    assert np.all(out == 0) and np.array_equal(integ, a["integ"])


def test_closed_forms_for_one_follower_and_one_leader():
    h = 0.7  # heading offset: NED x is the world's rotated y ... (ned.py)
    M = ned.world_to_ned(h)
    Ms = np.stack([M, M])
    pos = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.9]])
    u = np.array([[0.2, -0.1, 0.4]])  # the follower's command in its own NED frame
    integ = np.zeros((2, 3))
    out = np.zeros((2, 3))
    assert formation_setpoints(u, pos, np.array([1]), np.array([0]), Ms, True, 1.0, 2.0,
                               np.array([[0.1, 0.0, 5.0], [0, 0, 0]]), np.zeros(3), 1.0, integ,
                               np.zeros(2, bool), 0.01, 0.25, 1.0, 1.0, out)
    # follower, 2D: horizontal command kept (in its frame), NED z = -k_alt (alt - z) = -2 * 0.1
    np.testing.assert_allclose(out[1], [0.2, -0.1, -0.2], atol=1e-12)
    # leader: P on the plan with the altitude replaced by alt: e = (0.1, 0, 0) world -> M e in NED
    np.testing.assert_allclose(out[0], M @ np.array([0.1, 0.0, 0.0]), atol=1e-12)
    np.testing.assert_allclose(integ[0], [0.1 * 0.01, 0.0, 0.0], atol=1e-15)
    # speed limit: a fast follower command is scaled to vmax_h horizontally, z clipped to vmax_v
    u = np.array([[3.0, 4.0, 0.0]])
    assert formation_setpoints(u, pos, np.array([1]), np.array([0]), Ms, False, 1.0, 2.0, np.zeros((2, 3)),
                               np.zeros(3), 1.0, integ, np.zeros(2, bool), 0.01, 0.25, 0.5, 1.0, out)
    np.testing.assert_allclose(out[1], [0.3, 0.4, 0.0], atol=1e-12)


def test_one_vehicle_track_and_clip_are_the_formation_kernel_s():
    """track / clip_world (the start-position flight and a brake's hold) against the reference's PI for
    one row and the limits: command, integral update (or hold), and the clip of (3,) and (k, 3)."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        target, pos, v_ff = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.2, 3)
        integ = rng.uniform(-0.5, 0.5, 3)
        gain, step, radius, vh, vv = 1.2, 0.01, float(rng.choice([0.25, 5.0])), 0.8, 0.4
        e = target - pos
        want = v_ff + gain * e + 0.5 * gain * gain * integ
        grows = np.hypot(want[0], want[1]) <= vh and abs(want[2]) <= vv and np.linalg.norm(e) < radius
        want_i = np.clip(integ + e * step, -0.5, 0.5) if grows else integ.copy()
        got_i = integ.copy()
        np.testing.assert_allclose(track(target, pos, v_ff, got_i, gain, step, radius, vh, vv), want, rtol=1e-12)
        np.testing.assert_allclose(got_i, want_i, rtol=1e-12, atol=1e-15)
    v = rng.normal(0, 1, (50, 3))
    h = np.hypot(v[:, 0], v[:, 1])
    want = v.copy()
    want[:, :2] *= np.minimum(1.0, 0.5 / h)[:, None]
    want[:, 2] = np.clip(v[:, 2], -0.3, 0.3)
    np.testing.assert_allclose(clip_world(v, 0.5, 0.3), want, rtol=1e-12)
    np.testing.assert_allclose(clip_world(v[3], 0.5, 0.3), want[3], rtol=1e-12)
    before = v.copy()
    assert clip_world(v, 0.5, 0.3) is not v
    np.testing.assert_array_equal(v, before)  # the input is left alone
    assert np.any(np.hypot(before[:, 0], before[:, 1]) > 0.5)  # ... though clipping it would change it


def test_leader_integral_term_closed_form_with_a_non_zero_integral():
    """The leader's PI with I != 0, by hand: v = v* + g e + (g^2 / 2) I, then I <- I + e step.

    gain 0.6: g = 0.6, g^2 / 2 = 0.18, g^2 = 0.36, g / 2 = 0.3 all differ, so a wrong factor shows.
    M = identity (the world -> NED map is not under test here, so the numbers read directly)."""
    Ms = np.stack([np.eye(3), np.eye(3)])
    pos = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    plan = np.array([[0.1, -0.05, 1.04], [0.0, 0.0, 0.0]])  # e = (0.1, -0.05, 0.04), |e| < 0.25
    v_plan = np.array([0.02, 0.01, 0.0])
    integ = np.array([[0.2, -0.1, 0.3], [0.0, 0.0, 0.0]])
    out = np.zeros((2, 3))
    assert formation_setpoints(np.zeros((1, 3)), pos, np.array([1]), np.array([0]), Ms, False, 1.0, 2.0, plan,
                               v_plan, 0.6, integ, np.zeros(2, bool), 0.01, 0.25, 5.0, 5.0, out)
    # v = (0.02 + 0.06 + 0.036, 0.01 - 0.03 - 0.018, 0 + 0.024 + 0.054)
    np.testing.assert_allclose(out[0], [0.116, -0.038, 0.078], rtol=1e-12)
    np.testing.assert_allclose(integ[0], [0.201, -0.1005, 0.3004], rtol=1e-12)
    # the single-vehicle tracker is the same PI
    i1 = np.array([0.2, -0.1, 0.3])
    got = track(plan[0], pos[0], v_plan, i1, 0.6, 0.01, 0.25, 5.0, 5.0)
    np.testing.assert_allclose(got, [0.116, -0.038, 0.078], rtol=1e-12)
    np.testing.assert_allclose(i1, [0.201, -0.1005, 0.3004], rtol=1e-12)
    # braking holds the integral, the command keeps its integral term
    integ = np.array([[0.2, -0.1, 0.3], [0.0, 0.0, 0.0]])
    assert formation_setpoints(np.zeros((1, 3)), pos, np.array([1]), np.array([0]), Ms, False, 1.0, 2.0, plan,
                               v_plan, 0.6, integ, np.array([True, False]), 0.01, 0.25, 5.0, 5.0, out)
    np.testing.assert_allclose(out[0], [0.116, -0.038, 0.078], rtol=1e-12)
    np.testing.assert_array_equal(integ[0], [0.2, -0.1, 0.3])


def test_leader_integral_is_bounded_to_half_a_metre_second():
    """The integral saturates at +-0.5 (m s) per axis: from 0.4995 a step of e * step = 0.002 ends at 0.5,
    from -0.4995 at -0.5; an axis inside the bound just adds e * step."""
    Ms = np.stack([np.eye(3), np.eye(3)])
    pos = np.zeros((2, 3))
    plan = np.array([[0.2, -0.2, 0.1], [0.0, 0.0, 0.0]])
    integ = np.array([[0.4995, -0.4995, 0.1], [0.0, 0.0, 0.0]])
    out = np.zeros((2, 3))
    assert formation_setpoints(np.zeros((1, 3)), pos, np.array([1]), np.array([0]), Ms, False, 1.0, 2.0, plan,
                               np.zeros(3), 0.6, integ, np.zeros(2, bool), 0.01, 1.0, 5.0, 5.0, out)
    np.testing.assert_allclose(integ[0], [0.5, -0.5, 0.101], rtol=1e-12)
    i1 = np.array([0.4995, -0.4995, 0.1])
    track(plan[0], pos[0], np.zeros(3), i1, 0.6, 0.01, 1.0, 5.0, 5.0)
    np.testing.assert_allclose(i1, [0.5, -0.5, 0.101], rtol=1e-12)


def test_follower_command_goes_to_the_world_by_M_transposed_and_back_by_M():
    """A 3D follower's command in its frame: v_world = M^T u, limits in the world, out = M v_world. With a
    proper rotation M (not symmetric, unlike the NED maps, which are reflections: M = M^T there) an
    unclipped command comes out unchanged, and the vertical limit acts on the world's vertical M^T u."""
    c, s = math.cos(0.7), math.sin(0.7)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(0.4), -math.sin(0.4)], [0.0, math.sin(0.4), math.cos(0.4)]])
    M = rx @ rz  # world -> frame
    assert not np.allclose(M, M.T)
    Ms = np.stack([np.eye(3), M])
    pos = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    u = np.array([[0.2, -0.1, 0.15]])
    out = np.zeros((2, 3))
    args = (pos, np.array([1]), np.array([0]), Ms, False, 1.0, 2.0, pos.copy(), np.zeros(3), 0.6, np.zeros((2, 3)),
            np.zeros(2, bool), 0.01, 0.25)
    assert formation_setpoints(u, *args, 5.0, 5.0, out)
    np.testing.assert_allclose(out[1], u[0], rtol=1e-12)
    vw = M.T @ u[0]
    vz = 0.5 * abs(vw[2])
    assert formation_setpoints(u, *args, 5.0, vz, out)
    np.testing.assert_allclose(out[1], M @ [vw[0], vw[1], math.copysign(vz, vw[2])], rtol=1e-12)
