"""Wind field for the SITL: constant mean + Dryden turbulence + discrete 1-cosine gusts.

The field's state lives in arrays consumed by :func:`sitl.kernels.wind_update`; :class:`WindField` builds them
from a :class:`sitl.config.WindConfig`, owns the seeded random generator (same seed -> identical wind), and can
also be run on its own (:meth:`WindField.run`) for measurements.
"""
from __future__ import annotations

import numpy as np

from . import kernels as K
from .config import WindConfig

#: stationary covariance of the normalised second-order Dryden states (see kernels.dryden_advance)
P_V = np.array([[1.0, 0.5], [0.5, 0.5]])


class WindField:
    """Wind at ``n`` vehicles.

    Attributes (all world Z-up, m/s): ``mean`` (n, 3) constant wind; ``turb_state`` (m, 5) normalised Dryden
    states, m = n (per vehicle) or 1 (global field); ``current`` (n, 3) wind at the last update.
    """

    def __init__(self, config: WindConfig, n: int):
        self.config = config
        self.n = n
        mean = np.asarray(config.mean, dtype=float)
        self.mean = np.ascontiguousarray(np.broadcast_to(mean, (n, 3)), dtype=float).copy()
        self.sigma = np.asarray(config.sigma, dtype=float).reshape(3)
        self.length = np.asarray(config.length_scales, dtype=float).reshape(3)
        if np.any(self.sigma < 0) or np.any(self.length <= 0):
            raise ValueError("Dryden sigma must be >= 0 and length scales > 0")
        self.turbulence_on = bool(np.any(self.sigma > 0))
        self.m = n if config.per_vehicle else 1
        self.params = np.array([
            float(config.airspeed_floor),
            float(config.fixed_airspeed) if config.fixed_airspeed else 0.0,
            1.0 if config.per_vehicle else 0.0,
            1.0 if self.turbulence_on else 0.0,
        ])
        if config.airspeed_floor <= 0 and not config.fixed_airspeed:
            raise ValueError("airspeed_floor must be > 0 (Dryden time constants are L / V)")
        self.rng = np.random.default_rng(config.seed)
        # start in the stationary distribution so statistics hold from t = 0
        self.turb_state = np.zeros((self.m, 5))
        if self.turbulence_on:
            z = self.rng.standard_normal((self.m, 5))
            lc = np.linalg.cholesky(P_V)
            self.turb_state[:, 0] = z[:, 0]
            self.turb_state[:, 1:3] = z[:, 1:3] @ lc.T
            self.turb_state[:, 3:5] = z[:, 3:5] @ lc.T
        g = list(config.gusts)
        self.g_t0 = np.array([x.t0 for x in g], dtype=float)
        self.g_dur = np.array([x.duration for x in g], dtype=float)
        self.g_amp = np.array([np.asarray(x.amplitude, dtype=float).reshape(3) for x in g]).reshape(len(g), 3)
        self.g_shape = np.array([{"pulse": 0, "ramp": 1}[x.shape] for x in g], dtype=np.int64)
        self.g_mask = np.zeros((len(g), n), dtype=np.bool_)
        for a, x in enumerate(g):
            if x.vehicles is None:
                self.g_mask[a, :] = True
            else:
                self.g_mask[a, list(x.vehicles)] = True
        if np.any(self.g_dur <= 0):
            raise ValueError("gust duration must be > 0")
        self.current = self.mean.copy()

    def noise(self, n_steps: int) -> np.ndarray:
        """Standard normals for ``n_steps`` updates, shape (n_steps, m, 5); (1, m, 5) zeros if turbulence is off."""
        if not self.turbulence_on:
            return np.zeros((1, self.m, 5))
        return self.rng.standard_normal((n_steps, self.m, 5))

    def kernel_args(self, noise: np.ndarray) -> tuple:
        """Arguments of :func:`sitl.kernels.wind_update` after ``(t, dt, vel)``, minus the output array."""
        return (self.mean, self.turb_state, self.params, self.sigma, self.length, noise, self.g_t0, self.g_dur,
                self.g_amp, self.g_shape, self.g_mask)

    def run(self, n_steps: int, dt: float, vel: np.ndarray | None = None, k0: int = 0) -> np.ndarray:
        """Advance the field alone for ``n_steps`` (vehicles held at velocity ``vel``) and return the wind
        at each step, shape (n_steps, n, 3)."""
        v = np.zeros((self.n, 3)) if vel is None else np.ascontiguousarray(np.broadcast_to(vel, (self.n, 3)), float)
        out = np.empty((n_steps, self.n, 3))
        noise = self.noise(n_steps)
        if noise.shape[0] != n_steps:
            noise = np.broadcast_to(noise, (n_steps, self.m, 5)).copy()
        K.wind_only_run(n_steps, k0, dt, v, *self.kernel_args(noise), out)
        if n_steps:
            self.current[:] = out[-1]
        return out
