"""`swarm replay SOURCE --scenario SCENARIO --out DIR`: run sensing and law on recorded poses."""

from __future__ import annotations

from pathlib import Path

from swarm.config.scenario import load_scenario
from swarm.errors import ConfigError, UserError

NAME = "replay"
ORDER = 40
HELP = ("run the ground station's sensing and law on a Motive CSV export or a run directory of `swarm run` "
        "and write what it would have sent")


def add_arguments(p):
    p.add_argument("source", help="a Motive CSV export, or a run directory written by `swarm run`")
    p.add_argument("--scenario", help="scenario with formation, control and mocap.bodies (a run directory's own "
                                      "config.yaml by default)")
    p.add_argument("--out", required=True, help="output directory")


def run(args) -> int:
    from swarm.mocap.motive_csv import MotiveCsvSource
    from swarm.sim.replay import replay, write_replay
    from swarm.sim.run_replay import is_run_dir

    import json

    import numpy as np

    frames = None
    src = Path(args.source)
    if not src.exists():
        raise ConfigError(f"{src}: no such file or directory")
    if is_run_dir(src) and args.scenario is None:
        return _replay_run_dir(src, Path(args.out))
    if args.scenario is None:
        raise UserError(f"{src}: --scenario is needed for a Motive export")
    s = load_scenario(args.scenario)
    mocap = s.sections.get("mocap")
    if mocap is None:
        raise UserError(f"{args.scenario}: replay needs a mocap section with bodies: {{agent id: rigid body name}}")
    kind = "recording" if src.is_dir() else (mocap.type if mocap.type in ("motive_csv", "recording") else "motive_csv")
    if kind == "recording":
        from swarm.sim.run_replay import RecordingSource

        if not is_run_dir(src):
            raise UserError(f"{src}: not a run directory of `swarm run` (no mocap.csv / config.yaml)")
        source = RecordingSource(src, mocap.bodies)
        if (src / "local_frames.json").exists():  # the frames the daemon fixed for each agent
            rec = json.loads((src / "local_frames.json").read_text())
            frames = {a: np.asarray(v["q_local_to_world"], float) for a, v in rec.items()}
    else:
        source = MotiveCsvSource(src, mocap.bodies, up_axis=mocap.up_axis, units=mocap.units,
                                 euler_order=mocap.euler_order)
    res = replay(s, source, mocap.bodies, local_frames=frames, max_speed=mocap.max_speed)
    summary = write_replay(Path(args.out), s, res, str(src))
    print(
        f"{s.name}: replayed {summary['frames']} frames of {src.name} ({summary['frames_all_tracked']} with every "
        f"body tracked, lost {summary['lost_frames']}); wrote {args.out}/timeseries.csv and summary.json"
    )
    return 0


def _replay_run_dir(src: Path, out: Path) -> int:
    """Re-run the law on what it consumed in flight; compare with the logged commands. Writes
    timeseries.csv (the core columns, then the replayed setpoints and the logged commands, full
    precision) and summary.json."""
    import csv
    import json

    import numpy as np

    from swarm.core.formation import f_of_positions
    from swarm.report.output import timeseries_header
    from swarm.sim.run_replay import replay_run

    r = replay_run(src)
    f = r.scenario.formation
    fol = [f.ids[i] for i in f.followers]
    out.mkdir(parents=True, exist_ok=True)
    header = timeseries_header(r.scenario) + [f"sp_{a}_{c}" for a in fol for c in "xyz"] \
        + [f"logged_u_{a}_{c}" for a in fol for c in "xyz"]
    norms = []
    with open(out / "timeseries.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for k in range(len(r.t)):
            err = f_of_positions(r.positions[k], f.edges, f.rho) - f.f_star
            norms.append(float(np.linalg.norm(err)))
            sp = np.where(r.freeze[k][:, None], np.nan, r.u[k])  # braking followers held position instead
            vals = [r.t[k], *r.positions[k].reshape(-1), *err, *r.w_hat[k].reshape(-1), *r.u[k].reshape(-1),
                    *sp.reshape(-1), *r.u_logged[k].reshape(-1)]
            w.writerow(["" if not np.isfinite(x) else repr(float(x)) for x in vals])
    summary = {"name": r.scenario.name, "source": str(src), "frames": int(len(r.t)), "identical": r.identical,
               "max_abs_diff": r.max_abs_diff, "dimension": f.dimension,
               "error_norm_initial": norms[0] if norms else None, "error_norm_final": norms[-1] if norms else None,
               "w_hat_final": {a: r.w_hat[-1, k].tolist() for k, a in enumerate(fol)} if len(r.t) else None}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    verdict = "identical to the logged setpoints" if r.identical else f"differ by up to {r.max_abs_diff:.3g} m/s"
    print(f"{r.scenario.name}: replayed {len(r.t)} law steps of {src}: commands {verdict}; wrote {out}/timeseries.csv")
    return 0 if r.identical else 1
