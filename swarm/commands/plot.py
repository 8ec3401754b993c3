"""`swarm plot DIR`: PNG figures like the paper's from a run directory."""

from __future__ import annotations

from pathlib import Path

from swarm.errors import ConfigError, UserError

NAME = "plot"
ORDER = 30
HELP = "draw trajectories, elevation-angle errors, estimates and commands of a run directory"


def add_arguments(p):
    p.add_argument("run_dir", help="directory written by `swarm simulate` (or a later run)")


def run(args) -> int:
    from swarm.report.plotting import plot_run

    d = Path(args.run_dir)
    if not d.exists():
        raise ConfigError(f"{d}: no such directory")
    if not d.is_dir():
        raise UserError(f"{d}: not a directory")
    if (d / "sweep.csv").is_file():  # a sweep directory (`swarm sweep`): the aggregate figures
        from swarm.report.sweep_plot import plot_sweep

        for path in plot_sweep(d):
            print(path)
        return 0
    for path in plot_run(d):
        print(path)
    return 0
