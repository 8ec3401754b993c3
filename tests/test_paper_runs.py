"""The paper's simulations (Figures 3 and 4), their baselines, and Theorem 3."""

import dataclasses

import numpy as np
import pytest

from swarm.config.scenario import load_scenario
from swarm.sim.kinematic import settling_time, simulate
from swarm.core.law import sig
from swarm.core.rotations import quat_to_matrix


def _run(paper_dir, name, **control):
    s = load_scenario(paper_dir / f"{name}.yaml")
    if control:
        s = dataclasses.replace(s, control=dataclasses.replace(s.control, **control))
    return s, simulate(s, progress=False)


def _total_local(s, r):
    """Q_i^T (w_i - v*) per follower: the total constant disturbance in i's frame (Theorem 3)."""
    v = s.leader_velocity(float(r.t[-1]))
    return np.array([quat_to_matrix(r.local_frames[i]).T @ (s.simulation.disturbance[i] - v)
                     for i in s.formation.followers])


@pytest.mark.parametrize("name", ["fig3_tetrahedron_3d", "fig4_hexagon_2d", "experiment_triangle_2d"])
def test_paper_runs_settle_with_random_local_frames(paper_dir, name):
    s, r = _run(paper_dir, name)
    assert s.simulation.local_frames_spec == "random"
    assert not np.allclose(r.local_frames[s.formation.followers], [1, 0, 0, 0])
    norm = np.linalg.norm(r.errors, axis=1)
    ts = settling_time(r.t, norm)
    assert ts is not None and ts < r.t[-1]
    assert norm[-1] < 0.05 * norm[0]


def test_fig4_reaches_the_hexagon_itself_and_tracks_the_leaders(paper_dir):
    s, r = _run(paper_dir, "fig4_hexagon_2d")
    p = r.positions[-1, :, :2]
    shape = s.formation.desired_shape
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)
    want = np.linalg.norm(shape[:, None] - shape[None], axis=-1)
    assert np.abs(dist - want).max() < 0.05  # all 15 pairwise distances, not only the 9 edges
    # followers move with the leaders' velocity at the end (formation tracking, section 4)
    v = (r.positions[-1] - r.positions[-11]) / (r.t[-1] - r.t[-11])
    assert np.allclose(v[:, :2], [0.1, 0.1], atol=0.01)
    assert np.all(r.positions[:, :, 2] == 0.0)  # a 2D formation never leaves its plane


def _ke0_lower_bound(s, r):
    """With ke = 0 the equilibrium needs k_p sig(s_i)^alpha = -Q_i^T (w_i - v*), so
    s_i = -sig(Q_i^T (w_i - v*) / k_p)^(1/alpha). Since s_i = sum_j g_ij z_ij with unit g,
    ||s_i||^2 <= deg_i sum_j z_ij^2, and each edge is counted by at most two followers:
    ||z||^2 >= (1/2) sum_i ||s_i||^2 / deg_i."""
    f = s.formation
    total = _total_local(s, r)
    a = s.control.alpha
    bound = 0.0
    for row, i in enumerate(f.followers):
        s_i = sig(total[row] / s.control.kp, 1.0 / a)
        deg = int(np.sum((f.edges[:, 0] == i) | (f.edges[:, 1] == i)))
        bound += (s_i @ s_i) / deg
    return np.sqrt(0.5 * bound)


@pytest.mark.parametrize("name", ["fig3_tetrahedron_3d", "fig4_hexagon_2d"])
def test_without_estimate_the_error_stalls_above_the_derived_bound(paper_dir, name):
    s, r = _run(paper_dir, name, ke=0.0)
    norm = np.linalg.norm(r.errors, axis=1)
    bound = _ke0_lower_bound(s, r)
    assert bound > 1.0
    assert norm[-1] >= bound * (1 - 1e-3)
    assert settling_time(r.t, norm) is None
    # and it has settled there: the last quarter of the run changes by less than 1 %
    q = int(0.75 * len(norm))
    assert abs(norm[-1] - norm[q]) < 0.01 * norm[-1]
    _, r_ftiss = _run(paper_dir, name)
    assert norm[-1] > 50 * np.linalg.norm(r_ftiss.errors[-1])


def test_theorem3_estimate_converges_to_total_disturbance(paper_dir):
    """Fig. 4 (moving leaders): w_hat_i -> Q_i^T (w_i - v*). Theorem 3 gives no rate; we measured
    a worst relative deviation of 5.5 % at 30 s, 2.9 % at 60 s and 2.0 % at 90 s. Assert the bound
    at 60 s with margin, and that the deviation keeps shrinking."""
    s = load_scenario(paper_dir / "fig4_hexagon_2d.yaml")
    r = simulate(s, duration=60.0, progress=False)
    total = _total_local(s, r)
    scale = np.linalg.norm(total, axis=1).min()

    def dev(T):
        k = int(np.searchsorted(r.t, T - 1e-9))
        return np.linalg.norm(r.w_hat[k] - total, axis=1).max() / scale

    assert dev(60.0) < 0.04
    assert dev(60.0) < 0.7 * dev(30.0) < 0.7 * dev(15.0)
    # the estimate is expressed in each follower's own frame: it differs from the world-frame value
    world = s.simulation.disturbance[s.formation.followers] - s.leader_velocity(0.0)
    assert np.abs(total - world).max() > 0.1


def test_linear_law_is_frame_equivariant(paper_dir):
    """With alpha = 1 the law is Q_i^T times a world-frame law: world trajectories do not depend on
    the local frames. (The sig() of eq. 18 acts per local axis, so with alpha < 1 they do.)"""
    s = load_scenario(paper_dir / "fig3_tetrahedron_3d.yaml")
    s = dataclasses.replace(s, control=dataclasses.replace(s.control, alpha=1.0))
    ident = np.tile([1.0, 0, 0, 0], (4, 1))
    r1 = simulate(s, duration=5.0, progress=False)
    r2 = simulate(s, duration=5.0, local_frames=ident, progress=False)
    assert np.allclose(r1.positions, r2.positions, atol=1e-9)
    s = load_scenario(paper_dir / "fig3_tetrahedron_3d.yaml")
    r3 = simulate(s, duration=5.0, progress=False)
    r4 = simulate(s, duration=5.0, local_frames=ident, progress=False)
    assert np.abs(r3.positions - r4.positions).max() > 1e-3
