"""Integrator accuracy of the fixed-step physics against closed forms (motors off, so no drag, no control)."""
from __future__ import annotations

import numpy as np

from sitl.vehicles import VehicleBank

G = 9.81


def _free_body(rate_hz: float, v0, w0, z0: float = 100.0) -> VehicleBank:
    b = VehicleBank(1, physics_rate_hz=rate_hz, initial_positions=[[0.0, 0.0, z0]])
    b.vel[0] = v0
    b.omega[0] = w0
    return b


def test_free_fall_is_exact():
    """Heun + trapezoid is exact for constant acceleration: x = x0 + v0 t - g t^2 / 2."""
    v0 = np.array([1.0, -2.0, 3.0])
    b = _free_body(1000.0, v0, [0, 0, 0])
    b.run_for(2.0)
    t = b.t
    assert t == 2.0
    expect = np.array([0.0, 0.0, 100.0]) + v0 * t + np.array([0, 0, -0.5 * G * t * t])
    np.testing.assert_allclose(b.pos[0], expect, atol=1e-9)
    np.testing.assert_allclose(b.vel[0], v0 + np.array([0, 0, -G * t]), atol=1e-9)


def test_constant_rate_rotation_is_exact():
    """Torque-free spin about a principal axis keeps omega constant; the exponential-map update is then exact."""
    for axis in range(3):
        w = np.zeros(3)
        w[axis] = 7.0
        b = _free_body(1000.0, [0, 0, 0], w)
        b.run_for(1.5)
        ang = 7.0 * b.t
        q = np.zeros(4)
        q[0] = np.cos(ang / 2)
        q[1 + axis] = np.sin(ang / 2)
        assert abs(abs(np.dot(b.quat[0], q)) - 1.0) < 1e-12
        np.testing.assert_allclose(b.omega[0], w, atol=1e-12)


def _tumble(rate_hz: float):
    b = _free_body(rate_hz, [0, 0, 0], [3.0, 1.0, 2.0], z0=1000.0)
    b.run_for(1.0)
    return b.quat[0].copy(), b.omega[0].copy()


def test_second_order_convergence_torque_free_tumble():
    """Asymmetric tumble (Euler's equations, no closed form used): error vs a 32 kHz reference falls ~4x per
    halving of dt, i.e. the scheme is second order; also kinetic energy and |L| are conserved to O(dt^2)."""
    q_ref, w_ref = _tumble(32000.0)
    errs = []
    for rate in (500.0, 1000.0, 2000.0):
        q, w = _tumble(rate)
        q = q if np.dot(q, q_ref) >= 0 else -q
        errs.append(np.linalg.norm(q - q_ref) + np.linalg.norm(w - w_ref))
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 3.3 < r1 < 4.7 and 3.3 < r2 < 4.7, (errs, r1, r2)
    assert errs[1] < 1e-4  # 1 kHz default: tiny absolute error over a 1 s tumble


def test_energy_and_momentum_conserved_in_tumble():
    b = _free_body(1000.0, [0, 0, 0], [3.0, 1.0, 2.0], z0=1000.0)
    J = np.array(b.airframes[0].inertia)

    def invariants():
        w = b.omega[0]
        q = b.quat[0]
        wq, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - wq * z), 2 * (x * z + wq * y)],
                      [2 * (x * y + wq * z), 1 - 2 * (x * x + z * z), 2 * (y * z - wq * x)],
                      [2 * (x * z - wq * y), 2 * (y * z + wq * x), 1 - 2 * (x * x + y * y)]])
        return 0.5 * np.sum(J * w * w), R @ (J * w)

    e0, L0 = invariants()
    b.run_for(3.0)
    e1, L1 = invariants()
    assert abs(e1 / e0 - 1) < 1e-5
    assert np.linalg.norm(L1 - L0) / np.linalg.norm(L0) < 1e-4
