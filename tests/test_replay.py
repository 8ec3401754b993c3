"""Replay: the flight data path on recorded poses."""

import csv
import dataclasses
import json

import numpy as np

from conftest import SHARED
from swarm.cli import main
from swarm.config.scenario import load_scenario
from swarm.sim.kinematic import simulate
from swarm.mocap.synthetic import SyntheticSource
from swarm.sim.replay import replay


def _sim_and_source(paper_dir, lose=None):
    s = load_scenario(paper_dir / "fig4_hexagon_2d.yaml")
    sim = dataclasses.replace(s.simulation, dt=0.005, sample_dt=0.005, duration=4.0)
    s = dataclasses.replace(s, simulation=sim)
    r = simulate(s, progress=False)
    names = {a: f"cf{a}" for a in s.formation.ids}
    pos = {names[a]: r.positions[:, k] for k, a in enumerate(s.formation.ids)}
    quat = {names[a]: np.tile(r.local_frames[k], (len(r.t), 1)) for k, a in enumerate(s.formation.ids)}
    valid = {n: np.ones(len(r.t), dtype=bool) for n in pos}
    if lose:
        name, a, b = lose
        valid[name][a:b] = False
    return s, r, names, SyntheticSource.from_arrays(r.t, pos, quat, valid)


def test_replaying_a_simulation_reproduces_its_commands(paper_dir):
    """Local frames from each body's first heading, the estimate integrated with the recording's
    time steps: the setpoints equal the simulator's own commands."""
    s, r, names, src = _sim_and_source(paper_dir)
    out = replay(s, src, names)
    assert np.allclose(out.local_frames[s.formation.followers], r.local_frames[s.formation.followers], atol=1e-12)
    assert np.abs(out.setpoints - r.u).max() < 1e-9
    assert np.abs(out.w_hat - r.w_hat).max() < 1e-9
    assert np.allclose(out.errors, r.errors, atol=1e-9)


def test_lost_body_brakes_its_observers_and_holds_their_estimates(paper_dir):
    s, r, names, src = _sim_and_source(paper_dir, lose=("cf5", 200, 260))
    out = replay(s, src, names)
    f = s.formation
    k5 = f.ids.index("5")
    # followers that see 5 (4, 6 and 5 itself) brake: zero setpoint, estimate held
    sees5 = [row for row, i in enumerate(f.followers) if f.ids[i] in ("4", "5", "6")]
    others = [row for row in range(len(f.followers)) if row not in sees5]
    assert np.all(np.isnan(out.positions[200:260, k5]))
    assert np.all(out.setpoints[200:260, sees5] == 0.0)
    assert np.all(np.isnan(out.u[200:260, sees5]))
    held = out.w_hat[201:261, sees5]
    assert np.all(held == held[0])
    # edges of 5 have no error value while it is lost; the others do
    e5 = [k for k, (a, b) in enumerate(f.edges) if k5 in (a, b)]
    assert np.all(np.isnan(out.errors[200:260][:, e5]))
    # a follower that sees no lost body goes on exactly as in the simulation until the loss
    # changes the others' motion (here: follower 3, which only sees 2 and 4)
    assert np.allclose(out.setpoints[:200, others], r.u[:200, others], atol=1e-9)
    assert out.lost_frames["5"] == 60


def test_replay_of_the_real_motive_take(tmp_path, paper_dir, capsys):
    take = SHARED / "data" / "motive" / "pathviewr_motive_1.23_3bodies.csv"
    cfg = paper_dir.parent / "replay" / "pathviewr_triangle.yaml"
    out = tmp_path / "rp"
    assert main(["replay", str(take), "--scenario", str(cfg), "--out", str(out)]) == 0
    with open(out / "timeseries.csv") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], rows[1:]
    assert len(data) == 934
    col = {h: k for k, h in enumerate(header)}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lost_frames"] == {"1": 1, "2": 2, "3": 186}
    empty3 = sum(1 for r in data if r[col["p3_x"]] == "")
    assert empty3 == 186
    # an error cell is l / h_c - l* / h_c from the horizontal positions in the same row
    for r in data[::50]:
        if r[col["p1_x"]] and r[col["p3_x"]]:
            l = np.hypot(float(r[col["p3_x"]]) - float(r[col["p1_x"]]), float(r[col["p3_y"]]) - float(r[col["p1_y"]]))
            assert np.isclose(float(r[col["err_1_3"]]), l / 0.15 - 0.3 / 0.15, atol=1e-8)
        else:
            assert r[col["err_1_3"]] == ""
    assert "sp_3_x" in header
