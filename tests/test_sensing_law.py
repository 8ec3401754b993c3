"""Bearings -> f (eqs. 7, 10), frame invariance, the law's closed form (eq. 18), faults."""

import warnings

import numpy as np
import pytest

from swarm.config.scenario import ControlGains
from swarm.core.controller import FormationController
from swarm.errors import GeometryFault
from swarm.core.formation import Formation, complete_edges
from swarm.core.law import FtissLaw, GeometryWarning, sig
from swarm.core.rotations import quat_multiply, quat_to_matrix, random_quats
from swarm.core.sensing import VirtualSensor


def _all_pairs(n):
    obs, nbr = zip(*[(i, j) for i in range(n) for j in range(n) if i != j])
    return np.array(obs), np.array(nbr)


@pytest.mark.parametrize("d", [2, 3])
def test_f_from_bearings_equals_l_over_rho(d):
    rng = np.random.default_rng(10 + d)
    n, rho = 7, 0.12
    p = rng.uniform(-2, 2, size=(n, 3))
    if d == 2:
        p[:, 2] = rng.uniform(-1, 1, size=n)  # altitude must not matter in 2D
    obs, nbr = _all_pairs(n)
    frames = random_quats(rng, n, yaw_only=(d == 2))
    sensor = VirtualSensor([str(k) for k in range(n)], obs, nbr, d, rho, frames)
    law = FtissLaw(np.zeros(len(obs), dtype=np.int64), np.zeros(len(obs)), 1, d, 1.0, 0.0, 0.5)
    f = law.elevation_functions(sensor.measure(p)).copy()
    e = p[nbr] - p[obs]
    if d == 2:
        e[:, 2] = 0.0
    assert np.allclose(f, np.linalg.norm(e, axis=1) / rho, rtol=1e-10)
    # every bearing is a unit vector, and 2D bearings to neighbours stay horizontal in local frames
    b = sensor.measure(p)
    assert np.allclose(np.linalg.norm(b.g, axis=1), 1.0)
    assert np.allclose(np.linalg.norm(b.aux1, axis=1), 1.0)
    if d == 2:
        assert np.allclose(b.g[:, 2], 0.0)


@pytest.mark.parametrize("d", [2, 3])
def test_f_is_independent_of_the_observer_frame(d):
    rng = np.random.default_rng(20 + d)
    n = 5
    p = rng.uniform(-2, 2, size=(n, 3))
    obs, nbr = _all_pairs(n)
    law = FtissLaw(np.zeros(len(obs), dtype=np.int64), np.zeros(len(obs)), 1, d, 1.0, 0.0, 0.5)
    ids = [str(k) for k in range(n)]
    f1 = law.elevation_functions(VirtualSensor(ids, obs, nbr, d, 0.1, random_quats(rng, n, d == 2)).measure(p)).copy()
    f2 = law.elevation_functions(VirtualSensor(ids, obs, nbr, d, 0.1, random_quats(rng, n, d == 2)).measure(p)).copy()
    assert np.allclose(f1, f2, rtol=1e-12)


def _tetra_controller(frames, kp=0.5, ke=0.1, alpha=0.5, v_max=None):
    shape = np.array([[-0.5, 0, 0], [0.5, 0, 0], [0, 0.866, 0], [0, 0.289, 0.816]])
    edges = complete_edges(4)
    f = Formation(
        ids=("1", "2", "3", "4"), leaders=np.array([0, 1]), followers=np.array([2, 3]), dimension=3, rho=0.1,
        edges=edges, desired_distances=np.linalg.norm(shape[edges[:, 1]] - shape[edges[:, 0]], axis=1),
        desired_shape=shape,
    )
    return f, FormationController(f, ControlGains(kp, ke, alpha, v_max), frames)


def test_law_matches_eq18_computed_independently_from_positions():
    rng = np.random.default_rng(3)
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    frames[2:] = random_quats(rng, 2)
    f, ctrl = _tetra_controller(frames)
    p = np.array([[-0.5, 0, 0], [0.5, 0, 0], [-0.1, -0.1, 0.8], [-0.2, 0.9, 0.5]])
    dt1, dt2 = 0.01, 0.037
    u1 = ctrl.step(p, dt1).copy()
    u2 = ctrl.step(p, dt2).copy()
    for row, i in enumerate(f.followers):
        qt = quat_to_matrix(frames[i]).T
        s = np.zeros(3)
        for k, (a, b) in enumerate(f.edges):
            if i in (a, b):
                j = b if a == i else a
                e = p[j] - p[i]
                l = np.linalg.norm(e)
                s += qt @ (e / l) * (l / f.rho - f.f_star[k])
        expect1 = 0.5 * np.sign(s) * np.abs(s) ** 0.5
        # the first measurement has no previous one: dt1 is ignored and w_hat is still 0
        assert np.allclose(u1[row], expect1, rtol=1e-10)
        # the second, dt2 later, first integrates the first's s over dt2 (forward Euler)
        assert np.allclose(ctrl.w_hat[row], -0.1 * s * dt2, rtol=1e-10)
        assert np.allclose(u2[row], expect1 - (-0.1 * s * dt2), rtol=1e-10)


def test_rotating_world_and_frames_together_leaves_local_commands_unchanged():
    rng = np.random.default_rng(7)
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    frames[2:] = random_quats(rng, 2)
    p = np.array([[-0.5, 0, 0], [0.5, 0, 0], [-0.1, -0.1, 0.8], [-0.2, 0.9, 0.5]])
    _, c1 = _tetra_controller(frames)
    u1 = [c1.step(p, 0.01).copy() for _ in range(3)]
    q = random_quats(rng, 1)[0]
    r = quat_to_matrix(q)
    frames2 = frames.copy()
    frames2[2:] = quat_multiply(q, frames[2:])
    _, c2 = _tetra_controller(frames2)
    u2 = [c2.step(p @ r.T + [3.0, -1.0, 2.0], 0.01).copy() for _ in range(3)]
    assert np.allclose(u1, u2, atol=1e-12)


def test_sig_is_odd_and_satisfies_x_dot_sig():
    x = np.array([-2.0, -0.3, 0.0, 0.5, 4.0])
    assert np.allclose(sig(-x, 0.5), -sig(x, 0.5))
    assert np.isclose(x @ sig(x, 0.5), np.sum(np.abs(x) ** 1.5))  # identity under eq. (1)


def test_saturation_scales_the_command_and_freezes_the_estimate():
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    p = np.array([[-0.5, 0, 0], [0.5, 0, 0], [-0.1, -0.1, 0.8], [-0.2, 0.9, 0.5]])
    _, free = _tetra_controller(frames)
    _, lim = _tetra_controller(frames, v_max=0.2)
    u_free = free.step(p, 0.01).copy()
    u_lim = lim.step(p, 0.01).copy()
    free.step(p, 0.01)
    lim.step(p, 0.01)
    for a, b in zip(u_free, u_lim):
        assert np.linalg.norm(a) > 0.2
        assert np.isclose(np.linalg.norm(b), 0.2)
        assert np.allclose(b / 0.2, a / np.linalg.norm(a))
    assert np.all(lim.w_hat == 0.0)  # conditional integration: no windup while saturated
    assert np.all(free.w_hat != 0.0)
    # an explicit freeze mask holds the estimate too
    _, c = _tetra_controller(frames)
    c.step(p, 0.01, freeze=np.array([True, False]))
    c.step(p, 0.01)
    assert np.all(c.w_hat[0] == 0.0) and np.all(c.w_hat[1] != 0.0)


def test_coincident_agents_raise_a_fault_not_nan():
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    _, c = _tetra_controller(frames)
    p = np.array([[-0.5, 0, 0], [0.5, 0, 0], [0.5, 0, 0], [-0.2, 0.9, 0.5]])
    with pytest.raises(GeometryFault, match="coincide"):
        c.step(p, 0.01)


def test_neighbour_inside_ball_is_a_fault_and_overlap_a_warning():
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    _, c = _tetra_controller(frames)
    p = np.array([[-0.5, 0, 0], [0.5, 0, 0], [0.5, 0.05, 0], [-0.2, 0.9, 0.5]])  # 0.05 m < r_c
    with pytest.raises(GeometryFault, match="inside its virtual ball"):
        c.step(p, 0.01)
    _, c = _tetra_controller(frames)
    p[2] = [0.5, 0.15, 0]  # r_c < 0.15 m < 2 r_c: balls overlap
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        u = c.step(p, 0.01)
    assert any(issubclass(w.category, GeometryWarning) for w in rec)
    assert np.all(np.isfinite(u))


def _s_from_positions(f, frames, p, i):
    """s_i = sum_j ^i g_ij (f_ij - f*_ij), from world positions (eq. 18): f = l / rho, ^i g = Q_i^T g."""
    qt = quat_to_matrix(frames[i]).T
    s = np.zeros(3)
    for k, (a, b) in enumerate(f.edges):
        if i in (a, b):
            e = p[b if a == i else a] - p[i]
            l = np.linalg.norm(e)
            s += qt @ (e / l) * (l / f.rho - f.f_star[k])
    return s


def test_estimate_integrates_the_previous_measurement_at_moving_positions():
    """Eq. (18) over three frames at three different positions, with k_p, k_e, alpha all distinct
    (and |s| far from 1), so that the update order and each gain show:

        w_1 = 0,  w_2 = -k_e s_1 dt_2,  w_3 = w_2 - k_e s_2 dt_3,  u_k = k_p sig(s_k)^alpha - w_k.

    Integrating the current s instead (an implicit step) gives w_2 = -k_e s_2 dt_2, a swapped
    k_p / alpha or k_p / k_e a different u: each differs here by far more than the tolerance."""
    rng = np.random.default_rng(5)
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    frames[2:] = random_quats(rng, 2)
    kp, ke, alpha = 0.8, 0.3, 0.6
    f, ctrl = _tetra_controller(frames, kp=kp, ke=ke, alpha=alpha)
    base = np.array([[-0.5, 0, 0], [0.5, 0, 0], [-0.1, -0.1, 0.8], [-0.2, 0.9, 0.5]])
    ps = [base, base + [[0, 0, 0], [0, 0, 0], [0.3, 0.2, -0.1], [0.1, -0.4, 0.2]],
          base + [[0, 0, 0], [0, 0, 0], [0.5, 0.6, -0.3], [0.3, -0.6, 0.1]]]
    dts = [0.01, 0.037, 0.021]
    us, ws = [], []
    for p, dt in zip(ps, dts):
        us.append(ctrl.step(p, dt).copy())
        ws.append(ctrl.w_hat.copy())
    for row, i in enumerate(f.followers):
        s = [_s_from_positions(f, frames, p, i) for p in ps]
        assert np.linalg.norm(s[1] - s[0]) > 0.5 * np.linalg.norm(s[0])  # the positions really differ
        assert np.all(np.abs(np.abs(s[0]) - 1.0) > 0.05)  # |s|^alpha != |s|: alpha shows
        w = [np.zeros(3), -ke * s[0] * dts[1]]
        w.append(w[1] - ke * s[1] * dts[2])
        for k in range(3):
            np.testing.assert_allclose(ws[k][row], w[k], rtol=1e-10, atol=1e-15)
            np.testing.assert_allclose(us[k][row], kp * np.sign(s[k]) * np.abs(s[k]) ** alpha - w[k], rtol=1e-10)


def test_reset_starts_the_estimate_afresh_without_integrating_the_old_s():
    """After reset() the next measurement is a first one again: w_hat stays 0 however long the dt (the s
    of the frames before the reset is not integrated), and the one after integrates that first one's s."""
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    f, ctrl = _tetra_controller(frames, kp=0.8, ke=0.3, alpha=0.6)
    p = np.array([[-0.5, 0, 0], [0.5, 0, 0], [-0.1, -0.1, 0.8], [-0.2, 0.9, 0.5]])
    ctrl.step(p, 0.01)
    ctrl.step(p, 0.02)
    assert np.all(ctrl.w_hat != 0.0)
    ctrl.law.reset()
    q = p + [[0, 0, 0], [0, 0, 0], [0.2, 0.1, 0.0], [0.0, -0.3, 0.1]]
    u = ctrl.step(q, 5.0).copy()
    assert np.all(ctrl.w_hat == 0.0)
    for row, i in enumerate(f.followers):
        s = _s_from_positions(f, frames, q, i)
        np.testing.assert_allclose(u[row], 0.8 * np.sign(s) * np.abs(s) ** 0.6, rtol=1e-10)
    ctrl.step(p, 0.04)
    for row, i in enumerate(f.followers):
        np.testing.assert_allclose(ctrl.w_hat[row], -0.3 * _s_from_positions(f, frames, q, i) * 0.04, rtol=1e-10)


def test_neighbour_inside_the_ball_anywhere_below_r_c_is_that_fault():
    """Eq. (10) needs l > r_c: at 0.07 m and 0.099 m with r_c = 0.1 m the sensor names the ball, not a
    later symptom (NaN tangents)."""
    frames = np.tile([1.0, 0, 0, 0], (4, 1))
    for d in (0.07, 0.099):
        _, c = _tetra_controller(frames)
        p = np.array([[-0.5, 0, 0], [0.5, 0, 0], [0.5, d, 0], [-0.2, 0.9, 0.5]])
        with pytest.raises(GeometryFault, match="inside its virtual ball"):
            c.step(p, 0.01)
