"""One yaw-from-quaternion: swarm.core.rotations.yaw_of_quat. The MAVLink boundary's world yaw
(swarm.vehicles.mavlink.ned.yaw_world_of_quat) and the flight's heading check (swarm.flight.safety)
use it, so all three agree bit for bit on any quaternion, one at a time or stacked."""

import math

import numpy as np
import pytest

from swarm.core.rotations import quat_from_yaw, quat_normalize, yaw_of_quat
from swarm.flight.safety import heading_disagreement_deg
from swarm.vehicles.mavlink import ned

pytestmark = pytest.mark.unit


def _quats():
    rng = np.random.default_rng(7)
    return {
        "unit": quat_normalize(rng.normal(size=(5000, 4))),
        "not unit": rng.normal(size=(5000, 4)) * 0.7,  # normalised first: the yaw of the rotation
        "yaw only": quat_from_yaw(rng.uniform(-math.pi, math.pi, 5000)),
        "near the poles": quat_normalize(np.array([[1e-9, 1.0, 1e-12, 1e-9], [0.5, 0.5, 0.5, 0.5], [0, 0, 1.0, 0]])),
    }


def test_the_boundary_and_the_core_give_the_same_bits():
    for name, q in _quats().items():
        batch = yaw_of_quat(q)
        one = np.array([ned.yaw_world_of_quat(x) for x in q])
        assert np.array_equal(one, batch), name
        assert all(isinstance(ned.yaw_world_of_quat(x), float) for x in q[:3])


def test_the_heading_check_uses_the_same_yaw():
    for name, q in _quats().items():
        assert np.array_equal(heading_disagreement_deg(yaw_of_quat(q), q), np.zeros(len(q))), name


def test_the_yaw_is_the_zyx_heading_of_the_rotation():
    """Against the formula on the normalised quaternion, and against quat_from_yaw's angle."""
    for name, q in _quats().items():
        w, x, y, z = quat_normalize(q).T
        ref = np.array([math.atan2(2 * (a * d + b * c), 1 - 2 * (c * c + d * d)) for a, b, c, d in zip(w, x, y, z)])
        assert np.allclose(yaw_of_quat(q), ref, rtol=0, atol=1e-13), name
    yaws = np.random.default_rng(3).uniform(-math.pi, math.pi, 1000)
    assert np.allclose(yaw_of_quat(quat_from_yaw(yaws)), yaws, rtol=0, atol=1e-12)
