"""`swarm simulate` / `swarm plot` outputs: columns, sampling, summary values recomputed from the CSV."""

import csv
import json

import numpy as np

from swarm.cli import main


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_simulate_writes_the_contracted_columns(tmp_path, paper_dir, capsys):
    out = tmp_path / "run"
    assert main(["simulate", str(paper_dir / "fig4_hexagon_2d.yaml"), "--out", str(out), "--duration", "2.005"]) == 0
    header, data = _read(out / "timeseries.csv")
    ids = ["1", "2", "3", "4", "5", "6"]
    expect = ["t"] + [f"p{a}_{c}" for a in ids for c in "xyz"]
    edges = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 1), (2, 4), (2, 5), (2, 6)]
    expect += [f"err_{i}_{j}" for i, j in edges]
    expect += [f"what_{a}_{c}" for a in ids[2:] for c in "xyz"]
    expect += [f"u_{a}_{c}" for a in ids[2:] for c in "xyz"]
    assert header == expect
    t = data[:, 0]
    # every 0.01 s of simulated time, plus the last step
    assert np.allclose(t[:-1], np.arange(len(t) - 1) * 0.01)
    assert np.isclose(t[-1], 2.005)
    # error columns are f - f* = l/h_c - l*/h_c, recomputed here from the position columns
    col = {h: data[:, k] for k, h in enumerate(header)}
    for i, j in edges:
        l = np.hypot(col[f"p{j}_x"] - col[f"p{i}_x"], col[f"p{j}_y"] - col[f"p{i}_y"])
        assert np.allclose(col[f"err_{i}_{j}"],
                           l / 0.15 - 1.0 / 0.15 * (np.sqrt(3) if (i, j) in [(2, 4), (2, 6)]
                                                    else 2.0 if (i, j) == (2, 5) else 1.0), atol=1e-8)
    summary = json.loads((out / "summary.json").read_text())
    errs = data[:, [header.index(f"err_{i}_{j}") for i, j in edges]]
    norm = np.linalg.norm(errs, axis=1)
    assert np.isclose(summary["error_norm_initial"], norm[0], rtol=1e-8)
    assert np.isclose(summary["error_norm_final"], norm[-1], rtol=1e-8)
    assert np.isclose(summary["max_abs_error_final"], np.abs(errs[-1]).max(), rtol=1e-8)
    for key in ("name", "wall_time_s", "version", "settling_time_s"):
        assert key in summary
    assert summary["name"] == "fig4_hexagon_2d"


def test_settling_time_follows_its_definition(tmp_path, paper_dir, capsys):
    out = tmp_path / "run"
    assert main(["simulate", str(paper_dir / "experiment_triangle_2d.yaml"), "--out", str(out)]) == 0
    header, data = _read(out / "timeseries.csv")
    errs = data[:, [k for k, h in enumerate(header) if h.startswith("err_")]]
    norm = np.linalg.norm(errs, axis=1)
    ts = json.loads((out / "summary.json").read_text())["settling_time_s"]
    k = int(np.searchsorted(data[:, 0], ts - 1e-9))
    assert np.all(norm[k:] < 0.05 * norm[0])
    assert norm[k - 1] >= 0.05 * norm[0]


def test_seed_changes_random_local_frames(tmp_path, paper_dir, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    cfg = str(paper_dir / "fig3_tetrahedron_3d.yaml")
    main(["simulate", cfg, "--out", str(a), "--duration", "0.5", "--seed", "1"])
    main(["simulate", cfg, "--out", str(b), "--duration", "0.5", "--seed", "2"])
    _, da = _read(a / "timeseries.csv")
    _, db = _read(b / "timeseries.csv")
    assert np.abs(da - db).max() > 1e-3  # local frames differ, so the local commands do


def test_plot_writes_figures(tmp_path, paper_dir, capsys):
    out = tmp_path / "run"
    main(["simulate", str(paper_dir / "fig3_tetrahedron_3d.yaml"), "--out", str(out), "--duration", "1"])
    assert main(["plot", str(out)]) == 0
    for name in ("trajectories", "errors", "estimates", "commands"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(tmp_path / "missing")]) == 2  # a missing path: one line, exit 2 (issue 19)
