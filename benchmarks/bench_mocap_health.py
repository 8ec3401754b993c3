"""Cost of the mocap health check per frame (vectorised over bodies), at 120 Hz with 4-100 bodies.

Run: python benchmarks/bench_mocap_health.py
"""

import time

import numpy as np

from swarm.mocap.health import MocapHealth

if __name__ == "__main__":
    for n in (4, 20, 100):
        h = MocapHealth([f"cf{i}" for i in range(n)], max_speed=5.0)
        rng = np.random.default_rng(0)
        p = rng.uniform(-3, 3, (n, 3))
        q = np.tile([1.0, 0, 0, 0], (n, 1))
        v = np.ones(n, dtype=bool)
        frames = 5000
        t0 = time.perf_counter()
        for k in range(frames):
            h.check(k / 120, p + 1e-4 * k, q, v)
        per = (time.perf_counter() - t0) / frames
        print(f"  {n:4d} bodies: {per * 1e6:8.1f} us per frame")
