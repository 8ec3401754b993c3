"""Sweep throughput of the quadrotor model: runs per second of the quadrotor Figure 3 run, 1 and 2 workers.

Each run is configs/paper/fig3_tetrahedron_3d_quadrotor.yaml in full: 4 simulated Crazyflies, 40 s at
1 kHz physics (40 000 steps, plus the 5 s settle before t = 0), the law at 100 Hz, Dryden turbulence
on, each run with its own random yaw frames (random draws of frames_seed). 1 worker runs in this
process; 2 workers is the ProcessPoolExecutor, its start-up (and each worker's numba cache load)
included. The kinematic model of the same file is timed alongside for comparison.

``--table DIR`` instead prints per-model, per-law statistics of a finished sweep directory (the tables
of docs/sweeps.md, e.g. of configs/sweeps/quadrotor_vs_kinematic_fig3.yaml).

Run: python benchmarks/bench_quadrotor_model.py [--runs 8] [--sample-dt 0.001] [--table DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import yaml

from swarm.sim.sweep import execute_run, load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "configs" / "paper" / "fig3_tetrahedron_3d_quadrotor.yaml"


def table(sweep_dir: Path) -> None:
    from swarm.report.sweep_plot import format_statistics, law_statistics, load_rows

    rows = load_rows(sweep_dir)
    for model in sorted({r["model"] for r in rows}):
        print(f"\nmodel {model}:\n")
        print(format_statistics(law_statistics([r for r in rows if r["model"] == model])))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--sample-dt", type=float, default=0.01)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--table", type=Path, help="print per-model statistics of a sweep directory and exit")
    a = ap.parse_args()
    if a.table:
        table(a.table)
        return
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"{a.runs} runs of {BASE.name}: 40 s simulated, physics dt 0.001, control 100 Hz, "
              f"sample_dt {a.sample_dt}")
        for model in ("quadrotor", "kinematic"):
            doc = {"name": f"bench_{model}", "base": str(BASE), "model": model, "sample_dt": a.sample_dt,
                   "random": {"n": a.runs, "seed": 11, "frames_seed": "random"}}
            (tmp / f"{model}.yaml").write_text(yaml.safe_dump(doc))
            sweep = load_sweep(tmp / f"{model}.yaml")
            execute_run(sweep.runs[0])  # numba compile / cache load in this process, not timed
            for w in a.workers:
                t0 = time.perf_counter()
                counts = run_sweep(sweep, tmp / f"out_{model}_{w}", workers=w, progress=False)
                el = time.perf_counter() - t0
                assert counts["ran"] == a.runs, counts
                print(f"  {model:9s} {w} worker(s): {el:6.2f} s wall, {a.runs / el:5.2f} runs/s, "
                      f"{a.runs * 40 / el:6.1f} simulated s per s ({counts['failed']} failed)")


if __name__ == "__main__":
    main()
