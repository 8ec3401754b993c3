"""Axis and unit conversions of swarm.mocap.axes, checked on poses whose truth is known."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.mocap import axes
from swarm.core.rotations import (
    quat_from_axis_angle,
    quat_multiply,
    quat_to_matrix,
    random_quats,
    rotate,
    yaw_of_quat,
)

M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def same_rotation(q1: np.ndarray, q2: np.ndarray, atol: float = 1e-9) -> bool:
    """q and -q are the same rotation."""
    return bool(np.allclose(q1, q2, atol=atol) or np.allclose(q1, -q2, atol=atol))


def test_axis_change_is_a_proper_rotation_about_x():
    assert np.allclose(axes.Y_UP_TO_Z_UP, M)
    assert np.isclose(np.linalg.det(axes.Y_UP_TO_Z_UP), 1.0)
    assert np.allclose(axes.Y_UP_TO_Z_UP @ axes.Y_UP_TO_Z_UP.T, np.eye(3))
    assert np.allclose(quat_to_matrix(axes.Q_Y_UP_TO_Z_UP), M)
    # Motive's up (+y) becomes the world's up (+z)
    assert np.allclose(axes.Y_UP_TO_Z_UP @ [0, 1, 0], [0, 0, 1])


def test_positions_y_up_and_millimetres_by_hand():
    assert np.allclose(axes.position_to_world([1.0, 2.0, 3.0], "y", "m"), [1.0, -3.0, 2.0])
    assert np.allclose(axes.position_to_world([1000.0, 2000.0, 3000.0], "y", "mm"), [1.0, -3.0, 2.0])
    assert np.allclose(axes.position_to_world([250.0, -40.0, 7.0], "z", "mm"), [0.25, -0.04, 0.007])
    assert np.allclose(axes.position_to_world([12.0, 3.0, -5.0], "z", "cm"), [0.12, 0.03, -0.05])
    p = axes.position_to_world([[np.nan, np.nan, np.nan], [0.0, 1.0, 0.0]], "y", "m")
    assert np.isnan(p[0]).all() and np.allclose(p[1], [0, 0, 1])


def test_round_trip_of_known_z_up_poses_through_y_up():
    rng = np.random.default_rng(4)
    p_world = rng.uniform(-3, 3, size=(50, 3))
    q_world = random_quats(rng, 50)
    # the inverse map by hand: (x, y, z)_zup -> (x, z, -y)_yup, in mm
    p_yup_mm = np.stack([p_world[:, 0], p_world[:, 2], -p_world[:, 1]], axis=1) * 1000.0
    assert np.allclose(axes.position_from_world(p_world, "y", "mm"), p_yup_mm)
    q_yup = axes.quat_from_world(q_world, "y")
    assert np.allclose(quat_to_matrix(q_yup), M.T @ quat_to_matrix(q_world) @ M)
    assert np.allclose(axes.position_to_world(p_yup_mm, "y", "mm"), p_world)
    assert np.allclose(axes.quat_to_world(q_yup, "y"), q_world)


def test_conjugation_by_hand_rotates_only_the_vector_part():
    q = np.array([0.121543, 0.134648, -0.97705, -0.111668])  # [w, x, y, z], near unit
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    assert np.allclose(axes.quat_to_world(q, "y"), [w, x, -z, y])


def test_conjugation_keeps_rotations_proper_and_equals_m_r_mt():
    q = random_quats(np.random.default_rng(1), 200)
    qw = axes.quat_to_world(q, "y")
    r = quat_to_matrix(qw)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(np.einsum("nij,nkj->nik", r, r), np.eye(3))
    assert np.allclose(r, M @ quat_to_matrix(q) @ M.T)
    assert np.allclose(np.linalg.norm(qw, axis=1), 1.0)


def test_yaw_90_about_motive_vertical_is_yaw_90_about_z():
    q_motive = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)  # yaw about Motive's +y
    q_world = axes.quat_to_world(q_motive, "y")
    assert np.isclose(yaw_of_quat(q_world), np.pi / 2)
    assert same_rotation(q_world, quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2))
    # the body's own x axis now points along world +y, its up stays world +z
    assert np.allclose(rotate(q_world, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])
    assert np.allclose(rotate(q_world, [0.0, 0.0, 1.0]), [0.0, 0.0, 1.0])
    for deg in (-170.0, -45.0, 30.0, 135.0):
        qm = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(deg))
        assert np.isclose(yaw_of_quat(axes.quat_to_world(qm, "y")), np.radians(deg))


def test_marker_on_body_lands_at_the_same_world_point_either_way():
    """A body point p + R v computed in Motive axes, then mapped, equals p_w + R_w (M v)."""
    rng = np.random.default_rng(7)
    q = random_quats(rng, 20)
    p = rng.uniform(-2, 2, (20, 3))
    v = rng.uniform(-0.1, 0.1, (20, 3))
    marker_yup = p + rotate(q, v)
    expected = axes.position_to_world(marker_yup, "y", "m")
    got = axes.position_to_world(p, "y", "m") + rotate(axes.quat_to_world(q, "y"), v @ M.T)
    assert np.allclose(got, expected)


def test_z_up_source_is_left_alone():
    q = random_quats(np.random.default_rng(2), 5)
    assert np.allclose(axes.quat_to_world(q, "z"), q)
    assert np.allclose(axes.position_to_world([1.0, 2.0, 3.0], "z", "m"), [1.0, 2.0, 3.0])


def test_xyzw_reorder():
    assert np.allclose(axes.xyzw_to_wxyz([0.1, 0.2, 0.3, 0.9]), [0.9, 0.1, 0.2, 0.3])
    assert np.allclose(axes.xyzw_to_wxyz([[1, 2, 3, 4], [5, 6, 7, 8]]), [[4, 1, 2, 3], [8, 5, 6, 7]])


def test_default_euler_order_is_motives_xyz():
    assert axes.DEFAULT_EULER_ORDER == "XYZ"


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_orders_compose_intrinsic_rotations(order):
    ang = np.array([-5.911591, 29.923708, 2.317891])  # degrees about X, Y, Z
    mats = {"X": rx(np.radians(ang[0])), "Y": ry(np.radians(ang[1])), "Z": rz(np.radians(ang[2]))}
    expected = mats[order[0]] @ mats[order[1]] @ mats[order[2]]
    assert np.allclose(quat_to_matrix(axes.euler_to_quat(ang, order)), expected)


def test_euler_single_axis_and_stacked():
    q = axes.euler_to_quat([[90.0, 0.0, 0.0], [0.0, 90.0, 0.0], [0.0, 0.0, -90.0]], "XYZ")
    assert same_rotation(q[0], quat_from_axis_angle(np.array([1.0, 0, 0]), np.pi / 2))
    assert same_rotation(q[1], quat_from_axis_angle(np.array([0, 1.0, 0]), np.pi / 2))
    assert same_rotation(q[2], quat_from_axis_angle(np.array([0, 0, 1.0]), -np.pi / 2))
    # XYZ (intrinsic) != ZYX for the same angles: the order matters
    a = [30.0, 40.0, 50.0]
    assert not same_rotation(axes.euler_to_quat(a, "XYZ"), axes.euler_to_quat(a, "ZYX"), atol=1e-3)
    qa = quat_multiply(
        quat_multiply(
            quat_from_axis_angle(np.array([1.0, 0, 0]), np.radians(30.0)),
            quat_from_axis_angle(np.array([0, 1.0, 0]), np.radians(40.0)),
        ),
        quat_from_axis_angle(np.array([0, 0, 1.0]), np.radians(50.0)),
    )
    assert same_rotation(axes.euler_to_quat(a, "XYZ"), qa)


def test_bad_keys_raise():
    with pytest.raises(ValueError):
        axes.check_euler_order("XXY")
    with pytest.raises(ValueError):
        axes.check_up_axis("x")
    assert axes.check_euler_order("zyx") == "ZYX"
    assert axes.unit_key("Millimeters") == "mm" and axes.unit_key("Meters") == "m"
    assert axes.unit_key("Inches") is None


def test_linear_maps_are_the_axis_conversions_as_exact_signed_permutations():
    from swarm.mocap import axes as ax

    rng = np.random.default_rng(6)
    p, q = rng.normal(size=(50, 3)), rng.normal(size=(50, 4))
    for up in ax.UP_AXES:
        P, Q = ax.linear_maps(up)
        np.testing.assert_allclose(p @ P, ax.position_to_world(p, up, "m"), atol=1e-15)
        np.testing.assert_allclose(q @ Q, ax.quat_to_world(q, up), atol=1e-15)
        for m in (P, Q):  # one +-1 per row and column, zeros elsewhere: finite values map exactly
            assert (set(np.unique(m)) <= {-1.0, 0.0, 1.0} and np.all(np.abs(m).sum(0) == 1)
                    and np.all(np.abs(m).sum(1) == 1))
