"""Shared helpers for the SITL vehicle-side tests."""
from __future__ import annotations

import math

import numpy as np

from sitl.config import Airframe, PidGains


def hover_drag_xy() -> float:
    """Linear horizontal drag coefficient (N per m/s) at hover rotor speed, from the airframe YAML."""
    return float(Airframe.load().hover_drag()[0])


def vel_kp_rad() -> float:
    """Velocity-loop P gain converted from deg per (m/s) to rad per (m/s)."""
    return PidGains.load().vel_kp[0] * math.pi / 180.0


def rise_and_overshoot(t: np.ndarray, y: np.ndarray, target: float) -> tuple[float, float]:
    """10-90 % rise time (s) and overshoot (fraction of target) of a step response."""
    t10 = t[np.argmax(y >= 0.1 * target)]
    t90 = t[np.argmax(y >= 0.9 * target)]
    return float(t90 - t10), float(y.max() / target - 1.0)
