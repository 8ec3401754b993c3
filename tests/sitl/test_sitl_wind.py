"""Dryden turbulence statistics, gusts, global/per-vehicle fields and seed determinism."""
from __future__ import annotations

import numpy as np

from sitl.config import EstimatorConfig, GustConfig, WindConfig
from sitl.vehicles import VehicleBank
from sitl.wind import WindField

SIGMA = (1.0, 0.7, 0.4)
LENGTH = (10.0, 10.0, 3.0)


def _measure(field: WindField, n_steps: int, dt: float, vel=None, chunk: int = 1000, every: int = 10):
    s1 = np.zeros(3)
    s2 = np.zeros(3)
    cnt = 0
    done = 0
    while done < n_steps:
        w = field.run(min(chunk, n_steps - done), dt, vel=vel, k0=done)[::every]
        s1 += w.sum(axis=(0, 1))
        s2 += (w ** 2).sum(axis=(0, 1))
        cnt += w.shape[0] * w.shape[1]
        done += chunk
    mean = s1 / cnt
    return mean, np.sqrt(s2 / cnt - mean ** 2)


def test_dryden_measured_std_matches_sigma_each_axis():
    """1000 independent vehicles x 20 s at 1 kHz, V = 5 m/s (T_u = 2 s, T_w = 0.6 s): std within 3 %."""
    f = WindField(WindConfig(sigma=SIGMA, length_scales=LENGTH, fixed_airspeed=5.0, seed=7), 1000)
    mean, std = _measure(f, 20000, 1e-3)
    np.testing.assert_allclose(std, SIGMA, rtol=0.03)
    assert np.all(np.abs(mean) < 0.05 * np.asarray(SIGMA))


def test_dryden_std_exact_with_varying_airspeed_and_coarse_step():
    """The discretisation keeps the variance at sigma^2 even with different airspeeds per vehicle
    (airspeed from vehicle speed, with the floor) and a coarse 20 ms step."""
    n = 1000
    vel = np.zeros((n, 3))
    vel[:, 0] = np.linspace(0.0, 8.0, n)  # airspeeds 1 (floor) .. 8 m/s
    f = WindField(WindConfig(sigma=SIGMA, length_scales=LENGTH, airspeed_floor=1.0, seed=3), n)
    mean, std = _measure(f, 3000, 0.02, vel=vel, every=2)
    np.testing.assert_allclose(std, SIGMA, rtol=0.04)


def test_dryden_u_correlation_time_is_L_over_V():
    """u is first-order: autocorrelation at lag T = L_u / V equals exp(-1)."""
    f = WindField(WindConfig(sigma=SIGMA, length_scales=LENGTH, fixed_airspeed=5.0, seed=11), 2000)
    dt = 1e-2
    w = f.run(400, dt)[:, :, 0]  # 4 s; T_u = 2 s
    lag = int(round(2.0 / dt))
    a, b = w[:-lag].ravel(), w[lag:].ravel()
    rho = np.corrcoef(a, b)[0, 1]
    assert abs(rho - np.exp(-1.0)) < 0.03


def test_global_field_is_shared_and_per_vehicle_fields_differ():
    g = WindField(WindConfig(sigma=SIGMA, per_vehicle=False, seed=1), 4).run(200, 1e-3)
    assert np.all(g[:, 0] == g[:, 3])
    p = WindField(WindConfig(sigma=SIGMA, per_vehicle=True, seed=1), 4).run(200, 1e-3)
    assert not np.allclose(p[:, 0], p[:, 3])


def test_one_minus_cosine_gusts():
    gusts = (GustConfig(t0=1.0, duration=2.0, amplitude=(0.0, 3.0, 0.0)),
             GustConfig(t0=0.5, duration=1.0, amplitude=(1.0, 0.0, 0.0), shape="ramp", vehicles=[1]))
    f = WindField(WindConfig(mean=(0.2, 0.0, 0.0), gusts=gusts), 2)
    dt = 1e-3
    w = f.run(4001, dt)  # w[k] is the wind at t = k dt
    at = lambda t: w[int(round(t / dt))]
    np.testing.assert_allclose(at(0.9)[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(at(2.0)[:, 1], 3.0, atol=1e-9)   # pulse peak at the middle
    np.testing.assert_allclose(at(1.5)[:, 1], 1.5, atol=1e-9)   # half way up
    np.testing.assert_allclose(at(3.5)[:, 1], 0.0, atol=1e-12)  # back to zero
    assert at(0.4)[1, 0] == 0.2 and at(4.0)[1, 0] == 1.2      # ramp-and-hold on vehicle 1 only
    assert at(4.0)[0, 0] == 0.2
    np.testing.assert_allclose(at(1.0)[1, 0], 0.2 + 0.5, atol=1e-9)


def _flown(seed: int) -> VehicleBank:
    b = VehicleBank(3, seed=seed, wind=WindConfig(mean=(0.5, 0, 0), sigma=SIGMA, seed=seed),
                    estimator=EstimatorConfig(pos_noise_std=0.01, vel_noise_std=0.02))
    b.arm()
    b.set_position_target(None, b.pos + [0, 0, 1.0])
    b.run_for(3.0)
    return b


def test_same_seed_same_flight_different_seed_different_flight():
    a, b, c = _flown(5), _flown(5), _flown(6)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.wind, b.wind)
    assert not np.allclose(a.pos, c.pos)
    wa = WindField(WindConfig(sigma=SIGMA, seed=9), 2).run(500, 1e-3)
    wb = WindField(WindConfig(sigma=SIGMA, seed=9), 2).run(500, 1e-3)
    np.testing.assert_array_equal(wa, wb)
