"""swarm.setpoints: the formation step's vehicle commands in one kernel == the stacked numpy computation
(followers M^T u with the 2D altitude loop, leaders PI with anti-windup, speed limits, M v), and closed
forms for a single vehicle."""
import math

import numpy as np
import pytest

from swarm import ned
from swarm.setpoints import formation_setpoints, formation_setpoints_reference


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
