"""Replay of the ground station's own run directories (written by `swarm run`, swarm/recorder.py).

Two ways:

* :func:`replay_run` re-runs the law on exactly what it consumed in flight (``law_inputs.csv``:
  law time, time step, positions and freeze mask at full precision; ``law.json``: gains and Q_i),
  through the same :class:`~swarm.core.controller.FormationController`, and compares its commands with
  the logged ones: they are identical, bit for bit, unless the law changed.
* :class:`RecordingSource` yields the mocap frames as received (``mocap.csv``), a
  :class:`~swarm.mocap.source.PoseSource` like a Motive export, for `swarm.sim.replay.replay`.
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from swarm.config.scenario import ControlGains, Scenario, load_scenario
from swarm.core.controller import FormationController
from swarm.errors import ConfigError
from swarm.mocap.source import BodyPose, PoseFrame


def is_run_dir(path: Path) -> bool:
    return path.is_dir() and (path / "mocap.csv").exists() and (path / "config.yaml").exists()


def _need(path: Path) -> Path:
    if not path.exists():
        raise ConfigError(f"{path.parent}: not a complete run directory (no {path.name})")
    return path


@dataclass
class RunReplay:
    scenario: Scenario
    t: np.ndarray  # (T,) law time
    positions: np.ndarray  # (T, n, 3)
    freeze: np.ndarray  # (T, n_f)
    u: np.ndarray  # (T, n_f, 3) replayed commands (each follower's local NED frame)
    u_logged: np.ndarray  # (T, n_f, 3) commands the flight computed
    w_hat: np.ndarray  # (T, n_f, 3)

    @property
    def max_abs_diff(self) -> float:
        return float(np.max(np.abs(self.u - self.u_logged))) if self.u.size else 0.0

    @property
    def identical(self) -> bool:
        return bool(np.array_equal(self.u, self.u_logged))


def replay_run(rundir: str | Path) -> RunReplay:
    rundir = Path(rundir)
    s = load_scenario(_need(rundir / "config.yaml"))
    law = json.loads(_need(rundir / "law.json").read_text())
    f = s.formation
    q = np.array([law["local_frames"][a] for a in f.ids], float)
    g = law["gains"]
    ctrl = FormationController(f, ControlGains(g["kp"], g["ke"], g["alpha"], g.get("v_max")), q)
    n, fol = f.n, [f.ids[i] for i in f.followers]
    ts, ps, fz, us, ul, ws = [], [], [], [], [], []
    with open(_need(rundir / "law_inputs.csv"), newline="") as fh:
        rd = csv.reader(fh)
        header = next(rd)
        want = ["t", "dt"] + [f"p{a}_{c}" for a in f.ids for c in "xyz"] + [f"freeze_{a}" for a in fol] \
            + [f"u_{a}_{c}" for a in fol for c in "xyz"]
        if header != want:
            raise ConfigError(f"{rundir / 'law_inputs.csv'}: columns do not match the recorded formation")
        for row in rd:
            if len(row) != len(want):
                break  # the last line of a run killed mid-write
            vals = [float(x) for x in row]
            t, dt = vals[0], vals[1]
            p = np.array(vals[2:2 + 3 * n]).reshape(n, 3)
            k = 2 + 3 * n
            freeze = np.array(vals[k:k + len(fol)]) > 0.5
            u_log = np.array(vals[k + len(fol):]).reshape(len(fol), 3)
            u = ctrl.step(p, dt, freeze)
            ts.append(t), ps.append(p), fz.append(freeze), us.append(u.copy()), ul.append(u_log)
            ws.append(ctrl.w_hat.copy())
    shape = (0, len(fol), 3)
    return RunReplay(s, np.array(ts), np.array(ps).reshape(-1, n, 3), np.array(fz).reshape(-1, len(fol)),
                     np.array(us).reshape(shape if not us else (-1, len(fol), 3)),
                     np.array(ul).reshape(shape if not ul else (-1, len(fol), 3)),
                     np.array(ws).reshape(shape if not ws else (-1, len(fol), 3)))


class RecordingSource:
    """The mocap frames of a run directory as received (world Z-up, metres), keyed by rigid body name."""

    def __init__(self, rundir: str | Path, bodies: dict[str, str]):
        self.path = _need(Path(rundir) / "mocap.csv")
        self.bodies = bodies

    def __iter__(self) -> Iterator[PoseFrame]:
        with open(self.path, newline="") as fh:
            rd = csv.DictReader(fh)
            for k, row in enumerate(rd):
                if row.get("t") in (None, ""):
                    break
                out = {}
                for a, name in self.bodies.items():
                    if row.get(f"{a}_valid") == "1":
                        p = np.array([float(row[f"{a}_{c}"]) for c in "xyz"])
                        q = np.array([float(row[f"{a}_{c}"]) for c in ("qw", "qx", "qy", "qz")])
                        out[name] = BodyPose(name, p, q, True)
                    else:
                        out[name] = BodyPose(name, np.full(3, np.nan), np.full(4, np.nan), False)
                yield PoseFrame(t=float(row["t"]), bodies=out, frame_number=k)

    def close(self) -> None:
        pass
