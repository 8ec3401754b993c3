"""Figures like the paper's from a run directory's timeseries.csv (matplotlib, optional extra)."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np

from swarm.errors import UserError


def read_timeseries(path: Path) -> dict[str, np.ndarray]:
    """Columns of a timeseries.csv by name; empty cells become NaN."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise UserError(f"{path}: no such file (is this a run directory?)") from None
    if len(rows) < 2:
        raise UserError(f"{path}: no data rows")
    header = rows[0]
    data = np.array([[float(x) if x != "" else np.nan for x in r] for r in rows[1:]])
    return {name: data[:, k] for k, name in enumerate(header)}


def _groups(cols: dict[str, np.ndarray], prefix: str) -> list[str]:
    ids = []
    for name in cols:
        m = re.fullmatch(rf"{prefix}(.+)_x", name)
        if m:
            ids.append(m.group(1))
    return ids


def plot_run(run_dir: Path) -> list[Path]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UserError("plotting needs matplotlib: pip install 'ftiss-swarm[plot]'") from None
    run_dir = Path(run_dir)
    cols = read_timeseries(run_dir / "timeseries.csv")
    summary = {}
    if (run_dir / "summary.json").exists():
        summary = json.loads((run_dir / "summary.json").read_text())
    dim = int(summary.get("dimension", 3))
    name = summary.get("name", run_dir.name)
    t = cols["t"]
    agents = _groups(cols, "p")
    followers = set(_groups(cols, "what_"))
    out: list[Path] = []

    # trajectories, start and end marked (red: leaders, blue: followers, as in the paper)
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(projection="3d") if dim == 3 else fig.add_subplot()
    for a in agents:
        x, y, z = cols[f"p{a}_x"], cols[f"p{a}_y"], cols[f"p{a}_z"]
        color = "tab:blue" if a in followers else "tab:red"
        first = np.flatnonzero(np.isfinite(x))
        if first.size == 0:
            continue
        s, e = first[0], first[-1]
        if dim == 3:
            ax.plot(x, y, z, color=color, lw=1)
            ax.scatter([x[s]], [y[s]], [z[s]], color=color, marker="o", s=25)
            ax.scatter([x[e]], [y[e]], [z[e]], facecolors="none", edgecolors=color, marker="o", s=60)
            ax.text(x[e], y[e], z[e], f" {a}")
        else:
            ax.plot(x, y, color=color, lw=1)
            ax.plot(x[s], y[s], "o", color=color, ms=5)
            ax.plot(x[e], y[e], "o", mfc="none", mec=color, ms=9)
            ax.annotate(f" {a}", (x[e], y[e]))
    # desired shape drawn at the end: edges between final positions
    for c in cols:
        m = re.fullmatch(r"err_(.+)_(.+)", c)
        if m and f"p{m.group(1)}_x" in cols and f"p{m.group(2)}_x" in cols:
            i, j = m.group(1), m.group(2)
            xs = [cols[f"p{i}_x"][-1], cols[f"p{j}_x"][-1]]
            ys = [cols[f"p{i}_y"][-1], cols[f"p{j}_y"][-1]]
            if dim == 3:
                zs = [cols[f"p{i}_z"][-1], cols[f"p{j}_z"][-1]]
                ax.plot(xs, ys, zs, color="0.6", lw=0.7, ls="--")
            else:
                ax.plot(xs, ys, color="0.6", lw=0.7, ls="--")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if dim == 3:
        ax.set_zlabel("z (m)")
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    ax.set_title(f"{name}: trajectories (dots start, circles end)")
    out.append(_save(fig, run_dir / "trajectories.png"))

    # elevation-angle function errors
    fig, ax = plt.subplots(figsize=(7, 4))
    for c in cols:
        if c.startswith("err_"):
            ax.plot(t, cols[c], lw=1, label=c[4:].replace("_", "-"))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("f_ij - f*_ij")
    ax.set_title(f"{name}: elevation-angle errors")
    ax.grid(alpha=0.3)
    ax.legend(ncol=3, fontsize=7)
    out.append(_save(fig, run_dir / "errors.png"))

    for prefix, label, fname in (("what_", "w_hat (m/s, own frame)", "estimates.png"),
                                 ("u_", "u (m/s, own frame)", "commands.png")):
        ids = _groups(cols, prefix)
        if not ids:
            continue
        fig, ax = plt.subplots(figsize=(7, 4))
        for a in ids:
            for axis, ls in (("x", "-"), ("y", "--"), ("z", ":")):
                c = f"{prefix}{a}_{axis}"
                if c in cols and (dim == 3 or axis != "z"):
                    ax.plot(t, cols[c], ls=ls, lw=1, label=f"{a} {axis}")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(label)
        ax.set_title(f"{name}: {'disturbance estimates' if prefix == 'what_' else 'commands'}")
        ax.grid(alpha=0.3)
        ax.legend(ncol=4, fontsize=7)
        out.append(_save(fig, run_dir / fname))
    return out


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
