"""`swarm sweep SWEEP.yaml --out DIR`: many kinematic runs of one scenario, one CSV row per run."""

from __future__ import annotations

from pathlib import Path

from swarm.errors import UserError

NAME = "sweep"
ORDER = 25
HELP = "run a parameter sweep (grid / random draws over a base scenario) into DIR/sweep.csv"
DESCRIPTION = (
    "Run every run of a sweep file (docs/sweeps.md) not yet in DIR/sweep.csv, on local worker "
    "processes or on a Dask cluster (--scheduler), appending one row per finished run."
)


def add_arguments(p):
    p.add_argument("sweep", help="sweep YAML file (docs/sweeps.md)")
    p.add_argument("--out", required=True, help="output directory (re-running into it skips finished runs)")
    p.add_argument("--workers", type=int, help="local worker processes (default: os.cpu_count(); 1: in-process)")
    p.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 (needs dask[distributed])")
    p.add_argument("--dry-run", action="store_true", help="list the number of runs and exit")


def run(args) -> int:
    from swarm.sim.sweep import CSV_NAME, _prepare_table, load_sweep, run_sweep

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler is not None and args.workers is not None:
        raise UserError("--workers is for local runs; with --scheduler the cluster's workers run the sweep")
    sweep = load_sweep(args.sweep)
    out = Path(args.out)
    if args.dry_run:
        done = _prepare_table(out / CSV_NAME) if (out / CSV_NAME).exists() else set()
        left = sum(1 for r in sweep.runs if r.run_id not in done)
        print(f"sweep {sweep.name}: {len(sweep.runs)} runs, {left} to do")
        return 0
    counts = run_sweep(sweep, out, workers=args.workers, scheduler=args.scheduler)
    print(
        f"sweep {sweep.name}: {counts['ran']} runs done ({counts['failed']} failed), "
        f"{counts['skipped']} skipped as already done; wrote {out / CSV_NAME}"
    )
    return 0
