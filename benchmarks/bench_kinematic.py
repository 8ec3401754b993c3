"""Kinematic simulator speed: steps per second with the full sensing path in the loop.

Each step: virtual bearings for every directed follower edge (eqs. 7/10 inputs), f from bearings,
the FTISS law (eq. 18) with its estimate, and the Euler update of every agent. Random rigid
formations: 3D k-nearest-neighbour graphs (k = 6, at least 3n - 6 edges), 2 leaders, random local
frames. Run: python benchmarks/bench_kinematic.py
"""

from __future__ import annotations

import time

import numpy as np

from swarm.config.scenario import ControlGains
from swarm.core.controller import FormationController
from swarm.core.formation import Formation, rigidity_report
from swarm.sim.kinematic import _euler_step
from swarm.core.rotations import quat_to_matrix, random_quats


def knn_formation(n: int, k: int, seed: int = 0) -> Formation:
    rng = np.random.default_rng(seed)
    shape = rng.uniform(0, n ** (1 / 3) * 1.5, size=(n, 3))
    d = np.linalg.norm(shape[:, None] - shape[None], axis=-1)
    pairs = set()
    for i in range(n):
        for j in np.argsort(d[i])[1 : k + 1]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    edges = np.array(sorted(pairs), dtype=np.int64)
    assert len(edges) >= 3 * n - 6
    return Formation(
        ids=tuple(str(i) for i in range(n)), leaders=np.array([0, 1]), followers=np.arange(2, n), dimension=3,
        rho=0.01, edges=edges, desired_distances=np.linalg.norm(shape[edges[:, 1]] - shape[edges[:, 0]], axis=1),
        desired_shape=shape,
    )


def bench(n: int, seconds: float = 2.0) -> tuple[float, int]:
    if n == 4:
        shape = np.array([[-0.5, 0, 0], [0.5, 0, 0], [0, 0.866, 0], [0, 0.289, 0.816]])
        edges = np.array([(i, j) for i in range(4) for j in range(i + 1, 4)])
        f = Formation(("1", "2", "3", "4"), np.array([0, 1]), np.array([2, 3]), 3, 0.1, edges,
                      np.linalg.norm(shape[edges[:, 1]] - shape[edges[:, 0]], axis=1), shape)
    else:
        f = knn_formation(n, 6)
        if n <= 100:
            assert rigidity_report(f).rigid
    rng = np.random.default_rng(1)
    frames = np.tile([1.0, 0, 0, 0], (f.n, 1))
    frames[f.followers] = random_quats(rng, len(f.followers))
    ctrl = FormationController(f, ControlGains(0.5, 0.1, 0.5), frames)
    rf = np.ascontiguousarray(quat_to_matrix(frames[f.followers]))
    p = f.desired_shape + rng.normal(scale=0.05, size=f.desired_shape.shape)
    w = np.zeros((f.n, 3))
    w[f.followers] = 0.2
    v = np.zeros(3)
    dt = 1e-3
    for _ in range(50):  # JIT warm-up
        u = ctrl.step(p, dt)
        _euler_step(p, u, rf, w, f.followers, f.leaders, v, dt)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            u = ctrl.step(p, dt)
            _euler_step(p, u, rf, w, f.followers, f.leaders, v, dt)
        steps += 100
    return steps / (time.perf_counter() - t0), f.m


if __name__ == "__main__":
    targets = {4: 20_000, 100: None, 1000: 1_000}
    print("kinematic simulator, full sensing path, 3D, forward Euler")
    for n, target in targets.items():
        rate, m = bench(n)
        tgt = f"  (target >= {target:,})" if target else ""
        print(f"  n = {n:5d}  m = {m:5d}  {rate:12,.0f} steps/s{tgt}")
