"""Measured effect of rho, k_p, k_e and alpha on the Figure 4 run (kinematic model).

Prints settling time (5 % of the initial error norm), the final error norm, the final estimate
error and the peak command for one-at-a-time variations. Quoted in docs/tuning.md.
Run: python benchmarks/tuning_table.py
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from swarm.config.scenario import load_scenario
from swarm.core.formation import Formation
from swarm.core.metrics import settling_time
from swarm.sim.kinematic import simulate, total_disturbance_local

ROOT = Path(__file__).resolve().parents[1]


def run(s, label):
    r = simulate(s, progress=False)
    norm = np.linalg.norm(r.errors, axis=1)
    # compare distances, not f, across rho: report the edge-length error in metres too
    dist_err = np.linalg.norm(r.errors[-1]) * s.formation.rho
    tot = total_disturbance_local(s, r.local_frames, float(r.t[-1]))
    west = np.linalg.norm(r.w_hat[-1] - tot, axis=1).max()
    st = settling_time(r.t, norm)
    peak = np.linalg.norm(r.u, axis=2).max()
    print(f"  {label:24s} settle {('never' if st is None else f'{st:6.2f} s'):>8s}  |z_e| end {norm[-1]:8.4f}  "
          f"|l-l*| end {dist_err:7.4f} m  |w_hat-w| end {west:6.3f}  peak |u| {peak:6.2f} m/s")


def main():
    base = load_scenario(ROOT / "configs/paper/fig4_hexagon_2d.yaml")
    print("fig4_hexagon_2d (30 s), one change at a time")
    run(base, "paper (kp 1, ke .5, a .5)")
    for rho in (0.075, 0.3, 0.6):
        f = dataclasses.replace(base.formation, rho=rho)
        f = Formation(**{k: getattr(f, k) for k in f.__dataclass_fields__})
        run(dataclasses.replace(base, formation=f), f"rho {rho}")
    for kp in (0.5, 2.0):
        run(dataclasses.replace(base, control=dataclasses.replace(base.control, kp=kp)), f"kp {kp}")
    for ke in (0.1, 2.0):
        run(dataclasses.replace(base, control=dataclasses.replace(base.control, ke=ke)), f"ke {ke}")
    for a in (0.25, 0.75, 1.0):
        run(dataclasses.replace(base, control=dataclasses.replace(base.control, alpha=a)), f"alpha {a}")


if __name__ == "__main__":
    main()
