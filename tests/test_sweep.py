"""`swarm sweep`: rows equal direct simulations, resume, failures recorded, Dask equals local, errors."""

import csv
import dataclasses
import os

import numpy as np
import pytest
import yaml

from swarm.cli import main
from swarm.config.scenario import Ctx, load_scenario, parse_control, parse_simulation
from swarm.errors import ConfigError, GeometryFault
from swarm.sim.kinematic import settling_time, simulate
from swarm.sim.sweep import COLUMNS, METRIC_COLUMNS, build_scenario, execute_run, load_sweep, run_sweep

SHORT = {"duration": 2.0, "dt": 0.002}


def _write(tmp_path, body, name="s.yaml", base="fig3_tetrahedron_3d.yaml", paper=None):
    from tests.conftest import PAPER

    rel = os.path.relpath((paper or PAPER) / base, tmp_path)
    doc = {"name": "t", "base": rel, **SHORT, **body}
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_row_equals_a_direct_simulation(tmp_path, paper_dir):
    sw = load_sweep(_write(tmp_path, {
        "grid": {"alpha": [0.5, 1.0]},
        "fixed": {"disturbance_magnitude": 1.5, "disturbance_direction": "random", "disturbance_seed": 3,
                  "frames_seed": 5, "initial_std": 0.02, "initial_seed": 4},
    }))
    assert len(sw.runs) == 2
    out = tmp_path / "out"
    counts = run_sweep(sw, out, workers=1, progress=False)
    assert counts == {"total": 2, "skipped": 0, "ran": 2, "failed": 0}
    rows = {r["alpha"]: r for r in _rows(out / "sweep.csv")}
    assert set(rows) == {"0.5", "1.0"}

    # the documented semantics, rebuilt by hand from the base scenario
    s = load_scenario(paper_dir / "fig3_tetrahedron_3d.yaml")
    raw = dict(s.raw["simulation"], seed=5, local_frames="random", duration=2.0, dt=0.002, sample_dt=0.002)
    sim = parse_simulation(Ctx("t"), raw, s.formation)
    fol = s.formation.followers
    init = sim.initial.copy()
    init[fol] += np.random.default_rng(4).normal(scale=0.02, size=(len(fol), 3))
    rng = np.random.default_rng(3)
    w = np.zeros_like(sim.disturbance)
    for i in fol:
        v = rng.normal(size=3)
        w[i] = 1.5 * v / np.linalg.norm(v)
    s.simulation = dataclasses.replace(sim, initial=init, disturbance=w)
    for alpha in (0.5, 1.0):
        s.control = parse_control(Ctx("t"), dict(s.raw["control"], alpha=alpha))
        res = simulate(s, progress=False)
        norm = np.linalg.norm(res.errors, axis=1)
        row = rows[repr(alpha)]
        assert float(row["error_norm_final"]) == pytest.approx(norm[-1], rel=1e-12, abs=1e-15)
        assert float(row["error_norm_initial"]) == pytest.approx(norm[0], rel=1e-12)
        st = settling_time(res.t, norm)
        assert (row["settling_time_s"] == "") == (st is None)
        if st is not None:
            assert float(row["settling_time_s"]) == pytest.approx(st)
        assert float(row["peak_command_speed"]) == pytest.approx(np.linalg.norm(res.u, axis=2).max(), rel=1e-12)
        assert float(row["disturbance_norm_max"]) == pytest.approx(1.5)
        assert row["law"] == ("alpha=1" if alpha == 1.0 else "FTISS alpha<1")
        assert row["failure"] == ""


def test_resume_skips_exactly_the_finished_runs(tmp_path):
    p = _write(tmp_path, {"grid": {"kp": [0.5, 1.0]}, "random": {"n": 2, "seed": 1, "frames_seed": "random"}})
    sw = load_sweep(p)
    assert len(sw.runs) == 4
    out = tmp_path / "out"
    run_sweep(sw, out, workers=1, progress=False)
    table = out / "sweep.csv"
    lines = table.read_text().splitlines(keepends=True)
    assert len(lines) == 5
    kept = {r["run_id"] for r in csv.DictReader(lines[:3])}
    # as if the sweep had been killed after two rows, in the middle of writing the third
    table.write_text("".join(lines[:3]) + lines[3][:20])
    seen = []
    counts = run_sweep(load_sweep(p), out, workers=1, progress=False, on_row=lambda r: seen.append(r["run_id"]))
    assert counts["skipped"] == 2 and counts["ran"] == 2
    assert set(seen) == {r.run_id for r in sw.runs} - kept
    rows = _rows(table)
    assert sorted(r["run_id"] for r in rows) == sorted(r.run_id for r in sw.runs)
    assert run_sweep(load_sweep(p), out, workers=1, progress=False)["ran"] == 0


def test_run_ids_are_deterministic_and_parameter_bound(tmp_path):
    a = load_sweep(_write(tmp_path, {"random": {"n": 3, "seed": 2, "disturbance_magnitude": {"uniform": [0.5, 2]}}}))
    b = load_sweep(_write(tmp_path, {"random": {"n": 3, "seed": 2, "disturbance_magnitude": {"uniform": [0.5, 2]}}}))
    assert [r.run_id for r in a.runs] == [r.run_id for r in b.runs]
    assert len({r.run_id for r in a.runs}) == 3
    more = load_sweep(_write(tmp_path, {"random": {"n": 5, "seed": 2, "disturbance_magnitude": {"uniform": [0.5, 2]}}}))
    assert [r.run_id for r in more.runs[:3]] == [r.run_id for r in a.runs]  # more draws keep the earlier ones
    other = load_sweep(_write(tmp_path, {"random": {"n": 3, "seed": 3,
                                                    "disturbance_magnitude": {"uniform": [0.5, 2]}}}))
    assert not {r.run_id for r in other.runs} & {r.run_id for r in a.runs}
    longer = load_sweep(_write(tmp_path, {"duration": 3.0, "random": {"n": 3, "seed": 2,
                                                                      "disturbance_magnitude": {"uniform": [0.5, 2]}}}))
    assert not {r.run_id for r in longer.runs} & {r.run_id for r in a.runs}


def test_2d_random_directions_are_horizontal_and_have_the_magnitude(tmp_path):
    sw = load_sweep(_write(tmp_path, {"random": {"n": 3, "seed": 0, "disturbance_direction": "random",
                                                  "disturbance_magnitude": {"uniform": [0.5, 2.0]}}},
                           base="fig4_hexagon_2d.yaml"))
    for spec in sw.runs:
        sim = build_scenario(spec).simulation
        fol = [2, 3, 4, 5]
        assert np.all(sim.disturbance[:, 2] == 0)
        assert np.allclose(np.linalg.norm(sim.disturbance[fol], axis=1), spec.params["disturbance_magnitude"])
        assert np.all(sim.disturbance[:2] == 0)  # leaders untouched


def test_invalid_parameter_sets_and_faults_are_recorded_not_fatal(tmp_path, monkeypatch):
    sw = load_sweep(_write(tmp_path, {"grid": {"rho": [0.1, 0.6], "kp": [0.5, -1.0]}}))
    out = tmp_path / "out"
    counts = run_sweep(sw, out, workers=1, progress=False)
    assert counts["failed"] == 3 and counts["ran"] == 4
    rows = {(r["rho"], r["kp"]): r for r in _rows(out / "sweep.csv")}
    assert rows[("0.1", "0.5")]["failure"] == "" and rows[("0.1", "0.5")]["error_norm_final"] != ""
    assert "2 r_c" in rows[("0.6", "0.5")]["failure"] and rows[("0.6", "0.5")]["failure"].startswith("invalid:")
    assert "control.kp" in rows[("0.1", "-1.0")]["failure"]
    assert rows[("0.6", "0.5")]["error_norm_final"] == ""

    def boom(*a, **k):
        raise GeometryFault("agents 3 and 4 coincide at t = 1.2 s")

    monkeypatch.setattr("swarm.sim.kinematic.simulate", boom)
    row = execute_run(sw.runs[0])
    assert row["failure"] == "geometry fault: agents 3 and 4 coincide at t = 1.2 s"
    assert set(row) == set(COLUMNS)


def test_dask_results_equal_local_results_run_for_run(tmp_path):
    from conftest import require

    require("distributed")
    from distributed import LocalCluster

    p = _write(tmp_path, {"variants": {"ftiss": {}, "no_estimate": {"ke": 0.0}},
                          "random": {"n": 2, "seed": 4, "disturbance_direction": "random", "frames_seed": "random"}})
    sw = load_sweep(p)
    local = tmp_path / "local"
    run_sweep(sw, local, workers=2, progress=False)  # the process pool
    # a real TCP scheduler on loopback, with an in-process worker (two threads)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        counts = run_sweep(load_sweep(p), tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert counts["ran"] == 4 and counts["failed"] == 0
    a = {r["run_id"]: r for r in _rows(local / "sweep.csv")}
    b = {r["run_id"]: r for r in _rows(tmp_path / "dask" / "sweep.csv")}
    assert set(a) == set(b) == {r.run_id for r in sw.runs}
    for rid in a:
        for c in COLUMNS:
            if c != "wall_time_s":
                assert a[rid][c] == b[rid][c], (rid, c)


def test_sweep_file_errors_name_file_and_field(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"s\.yaml: model: unknown model 'sitl' \(known: kinematic, quadrotor\)"):
        load_sweep(_write(tmp_path, {"model": "sitl"}))
    with pytest.raises(ConfigError, match=r"s\.yaml: grid\.model\[1\]: unknown model 'quad'"):
        load_sweep(_write(tmp_path, {"grid": {"model": ["kinematic", "quad"]}}))
    with pytest.raises(ConfigError, match=r"s\.yaml: grid\.model: model is already set by the top-level model key"):
        load_sweep(_write(tmp_path, {"model": "kinematic", "grid": {"model": ["kinematic", "quadrotor"]}}))
    with pytest.raises(ConfigError, match=r"random\.model: uniform draws numbers: use choice or random for model"):
        load_sweep(_write(tmp_path, {"random": {"n": 2, "model": {"uniform": [0, 1]}}}))
    with pytest.raises(ConfigError, match=r"s\.yaml: grid\.gain: unknown axis"):
        load_sweep(_write(tmp_path, {"grid": {"gain": [1]}}))
    with pytest.raises(ConfigError, match=r"random\.alpha: alpha is already set in grid"):
        load_sweep(_write(tmp_path, {"grid": {"alpha": [1.0]}, "random": {"n": 2, "alpha": {"uniform": [0.3, 1]}}}))
    with pytest.raises(ConfigError, match=r"random\.kp\.uniform: low must be < high"):
        load_sweep(_write(tmp_path, {"random": {"n": 2, "kp": {"uniform": [2, 1]}}}))
    with pytest.raises(ConfigError, match=r"s\.yaml: base: no such scenario file"):
        load_sweep(_write(tmp_path, {}, base="nope.yaml"))
    # through the CLI: exit 2, one line
    bad = _write(tmp_path, {"repeats": 0})
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "s.yaml: repeats: expected an integer >= 1" in err[0]
    assert main(["sweep", str(_write(tmp_path, {})), "--out", str(tmp_path / "o"), "--workers", "0"]) == 1


def test_cli_sweep_then_plot(tmp_path, capsys):
    p = _write(tmp_path, {"variants": {"ftiss": {}, "linear": {"alpha": 1.0}, "no_estimate": {"ke": 0.0}},
                          "random": {"n": 2, "seed": 1, "disturbance_magnitude": {"uniform": [0.5, 2.0]}}})
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1"]) == 0
    assert "6 runs done (0 failed)" in capsys.readouterr().out
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1"]) == 0
    assert "0 runs done (0 failed), 6 skipped" in capsys.readouterr().out
    assert main(["plot", str(out)]) == 0
    printed = capsys.readouterr().out.split()
    assert str(out / "sweep_by_law.png") in printed
    assert str(out / "sweep_vs_disturbance_magnitude.png") in printed
    assert (out / "sweep_by_law.png").stat().st_size > 10000


def test_model_axis_runs_both_models_with_identical_columns(tmp_path, paper_dir):
    from swarm.sim.quadrotor import simulate_quadrotor

    p = _write(tmp_path, {"grid": {"model": ["kinematic", "quadrotor"]}, "repeats": 2, "sample_dt": 0.01,
                          "dt": 0.001, "random": {"n": 1, "seed": 3, "frames_seed": "random"}},
               base="fig3_tetrahedron_3d_quadrotor.yaml")
    sw = load_sweep(p)
    assert [r.params["model"] for r in sw.runs] == ["kinematic"] * 2 + ["quadrotor"] * 2
    out = tmp_path / "out"
    counts = run_sweep(sw, out, workers=1, progress=False)
    assert counts == {"total": 4, "skipped": 0, "ran": 4, "failed": 0}
    with open(out / "sweep.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert header == COLUMNS
    rows = _rows(out / "sweep.csv")
    assert all(set(r) == set(COLUMNS) and r["failure"] == "" for r in rows)
    by = {(r["model"], r["repeat"]): r for r in rows}
    for c in METRIC_COLUMNS:
        if c != "failure":
            assert all(by[k][c] != "" for k in by if c != "settling_time_s"), c
    assert by[("kinematic", "0")]["steps"] == by[("quadrotor", "0")]["steps"] == "2000"  # Euler / physics steps
    # kinematic repeats are identical; quadrotor repeats fly other turbulence (the base has wind)
    assert by[("kinematic", "0")]["error_norm_final"] == by[("kinematic", "1")]["error_norm_final"]
    assert by[("quadrotor", "0")]["error_norm_final"] != by[("quadrotor", "1")]["error_norm_final"]
    # a quadrotor row is exactly a direct simulate_quadrotor() of the run's scenario
    spec = next(r for r in sw.runs if r.params["model"] == "quadrotor" and r.params["repeat"] == 0)
    s = build_scenario(spec)
    assert s.simulation.model == "quadrotor" and s.simulation.quadrotor.seed == 0
    res = simulate_quadrotor(s, progress=False)
    assert float(by[("quadrotor", "0")]["error_norm_final"]) == np.linalg.norm(res.errors[-1])
    # the base's random_yaw frames: both models fly the same yaw-only frames of frames_seed
    kin = build_scenario(next(r for r in sw.runs if r.params["model"] == "kinematic"))
    assert np.array_equal(kin.simulation.local_frames, s.simulation.local_frames)
    assert kin.simulation.local_frames_spec == "random_yaw"
    assert build_scenario(sw.runs[3]).simulation.quadrotor.seed == 1


def test_crashes_are_recorded_failures(tmp_path):
    # the paper's |w| = 3.5 m/s on quadrotors at kp 0.1: follower 4 hits the floor (1 m below z = 0)
    sw = load_sweep(_write(tmp_path, {"model": "quadrotor", "duration": 6.0, "dt": 0.001,
                                      "fixed": {"kp": 0.1, "ke": 0.1}}))
    row = execute_run(sw.runs[0])
    assert row["failure"].startswith("crash: agent 4 hit the floor at t = 2.")
    assert row["model"] == "quadrotor" and row["error_norm_final"] is None
    assert set(row) == set(COLUMNS)
