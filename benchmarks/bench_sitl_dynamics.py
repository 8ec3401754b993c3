"""Speed benchmark (not a test): vehicle-steps per second of the SITL vehicle side.

One vehicle-step = one 1 kHz physics step of one vehicle including the onboard Crazyflie PID cascade
(100 Hz position/velocity, 500 Hz attitude/rate), the mixer, motors, battery, the estimator and Dryden wind
(turbulence on, per vehicle).  No sockets.  Run:

    .venv/bin/python benchmarks/bench_sitl_dynamics.py [--seconds 2.0]

Targets (2-core machine): >= 10,000 at N = 1, >= 500,000 at N = 100, >= 1,000,000 at N = 1000.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from sitl.config import WindConfig
from sitl.kernels import HAVE_NUMBA
from sitl.vehicles import VehicleBank


def bench(n: int, seconds: float) -> float:
    """Hovering-in-turbulence vehicle-steps per second for ``n`` vehicles, measured over ~``seconds`` wall time."""
    b = VehicleBank(n, wind=WindConfig(mean=(0.5, 0.0, 0.0), sigma=(0.3, 0.3, 0.1), seed=1))
    b.arm()
    b.set_position_target(None, b.pos + np.array([0.0, 0.0, 1.0]))
    b.step(1000)  # warm-up (and JIT compile on first use)
    steps = 1000
    while True:
        t0 = time.perf_counter()
        b.step(steps)
        el = time.perf_counter() - t0
        if el > seconds or steps > 50_000_000:
            return n * steps / el
        steps = int(steps * max(2.0, 1.2 * seconds / max(el, 1e-6)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="wall time per measurement")
    args = ap.parse_args()
    print(f"numba: {HAVE_NUMBA}")
    print(f"{'N':>6} {'vehicle-steps/s':>16} {'sim-time/wall-time':>20}")
    for n in (1, 10, 100, 1000):
        r = bench(n, args.seconds)
        print(f"{n:>6} {r:>16,.0f} {r / n / 1000.0:>19.1f}x")


if __name__ == "__main__":
    main()
