"""Run outputs: timeseries.csv and summary.json (the columns the issues define)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from swarm import __version__
from swarm.config.scenario import Scenario
from swarm.core.metrics import error_metrics
from swarm.sim.kinematic import SimResult, total_disturbance_local


def timeseries_header(scenario: Scenario) -> list[str]:
    f = scenario.formation
    cols = ["t"]
    for a in f.ids:
        cols += [f"p{a}_x", f"p{a}_y", f"p{a}_z"]
    cols += [f"err_{f.edge_label(k)}" for k in range(f.m)]
    for i in f.followers:
        a = f.ids[i]
        cols += [f"what_{a}_x", f"what_{a}_y", f"what_{a}_z"]
    for i in f.followers:
        a = f.ids[i]
        cols += [f"u_{a}_x", f"u_{a}_y", f"u_{a}_z"]
    return cols


def write_timeseries(path: Path, scenario: Scenario, res: SimResult) -> None:
    T = len(res.t)
    table = np.concatenate(
        [res.t[:, None], res.positions.reshape(T, -1), res.errors, res.w_hat.reshape(T, -1), res.u.reshape(T, -1)],
        axis=1,
    )
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(timeseries_header(scenario))
        for r in table:
            w.writerow([f"{x:.10g}" for x in r])


def summarize(scenario: Scenario, res: SimResult) -> dict:
    norm = np.linalg.norm(res.errors, axis=1)
    f = scenario.formation
    sim = scenario.simulation
    tot = total_disturbance_local(scenario, res.local_frames, float(res.t[-1]))
    total = {f.ids[i]: tot[r].tolist() for r, i in enumerate(f.followers)}
    return {
        "name": scenario.name,
        "version": __version__,
        "model": sim.model,
        "dimension": f.dimension,
        "n_agents": f.n,
        "n_edges": f.m,
        "duration_s": float(res.t[-1]),
        "dt_s": sim.dt,
        "steps": res.steps,
        **error_metrics(res.t, norm),
        "max_abs_error_final": float(np.abs(res.errors[-1]).max()),
        "wall_time_s": res.wall_time_s,
        "steps_per_second": res.steps / res.wall_time_s if res.wall_time_s > 0 else None,
        "w_hat_final": {f.ids[i]: res.w_hat[-1, r].tolist() for r, i in enumerate(f.followers)},
        "total_disturbance_local": total,
        "control": {"kp": scenario.control.kp, "ke": scenario.control.ke, "alpha": scenario.control.alpha},
    }


def write_outputs(out: Path, scenario: Scenario, res: SimResult) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    write_timeseries(out / "timeseries.csv", scenario, res)
    summary = summarize(scenario, res)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
