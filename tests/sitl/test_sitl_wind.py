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


# distinct length scales on every axis, so an axis using another's shows (T = L / V: 2.4 s, 1.4 s, 0.6 s)
LENGTH_DISTINCT = (12.0, 7.0, 3.0)
V_AIR = 5.0


def _dryden_r(tau, t):
    """Normalised autocorrelation of the output of (1 + sqrt(3) T s) / (1 + T s)^2 driven by white noise
    (the Dryden transverse spectrum Phi(w) ~ (1 + 3 T^2 w^2) / (1 + T^2 w^2)^2): R(tau) / sigma^2 =
    (1 - tau / (2 T)) exp(-tau / T) (the inverse Fourier transform of that spectrum; R(0) = 1)."""
    return (1.0 - tau / (2.0 * t)) * np.exp(-tau / t)


def test_dryden_v_w_autocorrelation_from_their_own_length_scales():
    """Monte-Carlo: 3000 independent vehicles, the v and w axes' autocorrelation at lags T/2, T, 2T of their
    own T = L / V against the closed form (zero at 2T), u's against exp(-tau / T_u)."""
    f = WindField(WindConfig(sigma=SIGMA, length_scales=LENGTH_DISTINCT, fixed_airspeed=V_AIR, seed=21), 3000)
    dt = 0.02
    w = f.run(600, dt)  # 12 s, started in the stationary distribution (mean 0, variance sigma^2)
    # estimator spread (8 seeds): std 0.012 for u (its T is longest), <= 0.005 for v and w; the bounds are
    # 4-5 of those, while a wrong length scale moves these values by 0.1 to 0.3
    for k, tol in ((0, 0.05), (1, 0.025), (2, 0.025)):
        t = LENGTH_DISTINCT[k] / V_AIR
        for frac in (0.5, 1.0, 2.0):
            lag = int(round(frac * t / dt))
            tau = lag * dt
            rho = np.mean(w[:-lag, :, k] * w[lag:, :, k]) / SIGMA[k] ** 2
            want = np.exp(-tau / t) if k == 0 else _dryden_r(tau, t)
            assert abs(rho - want) < tol, (k, frac, rho, want)


def test_dryden_v_w_correlation_is_exact_from_the_stationary_cross_covariance():
    """Deterministic: with the noise off, the normalised states started at x0 = P c^T (P the stationary
    covariance, c the output row, so y = sigma c x) evolve to c Phi(tau) P c^T = E[y(t + tau) y(t)] / sigma^2,
    which must equal (1 - tau / (2 T)) exp(-tau / T) with each axis's own T, at every step."""
    from sitl import kernels as K
    from sitl.wind import P_V

    f = WindField(WindConfig(sigma=SIGMA, length_scales=LENGTH_DISTINCT, fixed_airspeed=V_AIR, seed=1), 1)
    c = np.array([np.sqrt(3.0), 1.0 - np.sqrt(3.0)]) / np.sqrt(2.0)
    np.testing.assert_allclose(c @ P_V @ c, 1.0, rtol=1e-12)  # unit variance
    x0 = P_V @ c
    f.turb_state[0] = [1.0, x0[0], x0[1], x0[0], x0[1]]
    n, dt = 400, 0.01
    out = np.empty((n, 1, 3))
    K.wind_only_run(n, 0, dt, np.zeros((1, 3)), *f.kernel_args(np.zeros((n, 1, 5))), out)
    tau = dt * np.arange(1, n + 1)
    y = out[:, 0, :] / np.asarray(SIGMA)
    np.testing.assert_allclose(y[:, 0], np.exp(-tau / (LENGTH_DISTINCT[0] / V_AIR)), rtol=1e-9)
    for k in (1, 2):
        np.testing.assert_allclose(y[:, k], _dryden_r(tau, LENGTH_DISTINCT[k] / V_AIR), rtol=1e-9, atol=1e-12)


def test_dryden_time_constants_use_the_airspeed_relative_to_the_mean_wind():
    """T = L / V_a with V_a = |v - w_mean| (floored): noise off, u's state decays as exp(-t V_a / L_u).
    Mean wind 3 m/s along x: a vehicle at rest has V_a = 3, one flying with the wind the floor (0.5)."""
    from sitl import kernels as K

    f = WindField(WindConfig(mean=(3.0, 0.0, 0.0), sigma=SIGMA, length_scales=LENGTH_DISTINCT, airspeed_floor=0.5,
                             per_vehicle=True, seed=2), 3)
    vel = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])  # V_a = 3, 0 -> floor 0.5, 5
    f.turb_state[:] = [1.0, 0.0, 0.0, 0.0, 0.0]
    n, dt = 200, 0.01
    out = np.empty((n, 3, 3))
    K.wind_only_run(n, 0, dt, vel, *f.kernel_args(np.zeros((n, 3, 5))), out)
    tau = dt * np.arange(1, n + 1)
    for i, va in enumerate((3.0, 0.5, 5.0)):
        np.testing.assert_allclose(out[:, i, 0] - 3.0, SIGMA[0] * np.exp(-tau * va / LENGTH_DISTINCT[0]), rtol=1e-9)


def test_a_global_field_does_not_depend_on_the_number_of_vehicles_in_it():
    """One global field (per_vehicle off) is the weather, not the fleet's: the same seed gives the same wind
    for 2 vehicles as for 5 (one set of Dryden states, not one per vehicle that only the first is read of)."""
    cfg = WindConfig(mean=(1.0, 0.5, 0.0), sigma=SIGMA, length_scales=LENGTH_DISTINCT, per_vehicle=False, seed=4)
    a, b = WindField(cfg, 2), WindField(cfg, 5)
    wa, wb = a.run(300, 1e-2), b.run(300, 1e-2)
    np.testing.assert_array_equal(wa[:, 0], wb[:, 0])
    np.testing.assert_array_equal(wb[:, 0], wb[:, 4])
    assert a.turb_state.shape == b.turb_state.shape == (1, 5)
