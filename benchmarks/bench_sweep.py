"""Sweep throughput: runs per second of the kinematic Figure 3 run on 1 and 2 local workers.

Each run is configs/paper/fig3_tetrahedron_3d.yaml in full (40 s simulated at its dt 0.001,
40 000 steps) with its own random local frames (random draws of frames_seed). 1 worker runs in
this process; 2 workers is the ProcessPoolExecutor, its start-up (and each worker's numba cache
load) included in the time. The sweep default samples every step (sample_dt = dt) for the
chattering measure; --sample-dt 0.01 shows the cost of that.

Run: python benchmarks/bench_sweep.py [--runs 8] [--sample-dt 0.01]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import yaml

from swarm.sim.sweep import execute_run, load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "configs" / "paper" / "fig3_tetrahedron_3d.yaml"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--sample-dt", type=float, default=None)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        doc = {"name": "bench", "base": str(BASE), "random": {"n": a.runs, "seed": 11, "frames_seed": "random"}}
        if a.sample_dt:
            doc["sample_dt"] = a.sample_dt
        (tmp / "s.yaml").write_text(yaml.safe_dump(doc))
        sweep = load_sweep(tmp / "s.yaml")
        execute_run(sweep.runs[0])  # numba compile / cache load in this process, not timed
        print(f"{a.runs} runs of {BASE.name}: 40 s simulated, dt 0.001, sample_dt {a.sample_dt or 'dt'}")
        for w in a.workers:
            t0 = time.perf_counter()
            counts = run_sweep(sweep, tmp / f"out{w}", workers=w, progress=False)
            el = time.perf_counter() - t0
            assert counts["failed"] == 0 and counts["ran"] == a.runs
            print(f"  {w} worker(s): {el:6.2f} s wall, {a.runs / el:5.2f} runs/s, "
                  f"{a.runs * 40 / el:6.1f} simulated s per s")


if __name__ == "__main__":
    main()
