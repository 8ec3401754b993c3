"""Aggregate figures and statistics of a sweep directory's sweep.csv (matplotlib for the figures)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from swarm.errors import UserError
from swarm.sim.sweep import CSV_NAME, read_table

LAW_ORDER = ("FTISS alpha<1", "alpha=1", "ke=0")
LAW_COLOR = {"FTISS alpha<1": "tab:blue", "alpha=1": "tab:orange", "ke=0": "tab:red"}
#: numeric axes a figure is drawn against when they vary
PLOT_AXES = ("kp", "ke", "alpha", "rho", "disturbance_magnitude", "disturbance_norm_max", "initial_std")
LABELS = {
    "kp": "k_p", "ke": "k_e", "alpha": "alpha", "rho": "rho (m)",
    "disturbance_magnitude": "disturbance magnitude (m/s)",
    "disturbance_norm_max": "largest follower disturbance |w_i| (m/s)", "initial_std": "initial perturbation std (m)",
}


def _num(v: str) -> float:
    return float(v) if v not in ("", None) else math.nan


def load_rows(sweep_dir: Path) -> list[dict[str, str]]:
    path = Path(sweep_dir) / CSV_NAME
    if not path.exists():
        raise UserError(f"{path}: no such file (is this a sweep directory?)")
    rows = read_table(path)
    if not rows:
        raise UserError(f"{path}: no finished runs")
    return rows


def _laws(rows: list[dict[str, str]]) -> list[str]:
    present = {r["law"] for r in rows}
    return [x for x in LAW_ORDER if x in present] + sorted(present - set(LAW_ORDER))


def law_statistics(rows: list[dict[str, str]]) -> dict[str, dict[str, float]]:
    """Per law variant: counts, and median / 10-90 % quantiles of settling time and final error.

    Runs that never settle are counted in ``never`` and left out of the settling quantiles.
    """
    out = {}
    for law in _laws(rows):
        rs = [r for r in rows if r["law"] == law]
        ok = [r for r in rs if not r["failure"]]
        st = np.array([_num(r["settling_time_s"]) for r in ok])
        st = st[np.isfinite(st)]
        err = np.array([_num(r["error_norm_final"]) for r in ok])
        edge = np.array([_num(r["edge_length_error_final"]) for r in ok])
        peak = np.array([_num(r["peak_command_speed"]) for r in ok])
        ch = np.array([_num(r["chattering"]) for r in ok])

        def q(a: np.ndarray, p: float) -> float:
            return float(np.quantile(a, p)) if a.size else math.nan

        out[law] = {
            "runs": len(rs), "failed": len(rs) - len(ok), "never": len(ok) - len(st),
            "settling_median": q(st, 0.5), "settling_q10": q(st, 0.1), "settling_q90": q(st, 0.9),
            "error_median": q(err, 0.5), "error_q10": q(err, 0.1), "error_q90": q(err, 0.9),
            "edge_error_median": q(edge, 0.5), "peak_median": q(peak, 0.5), "peak_max": q(peak, 1.0),
            "chattering_median": q(ch, 0.5),
        }
    return out


def format_statistics(stats: dict[str, dict[str, float]]) -> str:
    """A Markdown table of :func:`law_statistics`."""
    lines = [
        "| law | runs | failed | never settled | settling median [q10, q90] | final error norm median [q10, q90] "
        "| edge error median | peak command median / max | chattering median |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for law, s in stats.items():
        lines.append(
            f"| {law} | {s['runs']} | {s['failed']} | {s['never']} | "
            + ("none settled" if math.isnan(s["settling_median"]) else
               f"{s['settling_median']:.2f} s [{s['settling_q10']:.2f}, {s['settling_q90']:.2f}]")
            + f" | {s['error_median']:.3g} "
            f"[{s['error_q10']:.3g}, {s['error_q90']:.3g}] | {s['edge_error_median'] * 1000:.2g} mm "
            f"| {s['peak_median']:.2f} / {s['peak_max']:.2f} m/s | {s['chattering_median']:.3g} m/s² |"
        )
    return "\n".join(lines)


def plot_sweep(sweep_dir: Path) -> list[Path]:
    """DIR/sweep_by_law.png and DIR/sweep_vs_<axis>.png for every numeric axis that varies."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UserError("plotting needs matplotlib: pip install matplotlib") from None
    sweep_dir = Path(sweep_dir)
    rows = load_rows(sweep_dir)
    ok = [r for r in rows if not r["failure"]]
    if not ok:
        raise UserError(f"{sweep_dir / CSV_NAME}: every run failed, nothing to plot")
    laws = _laws(ok)
    name = ok[0]["sweep"]
    written = []

    def settle(rs):  # never-settled runs drawn at the run's duration
        st = np.array([_num(r["settling_time_s"]) for r in rs])
        dur = np.array([_num(r["duration"]) for r in rs])
        never = ~np.isfinite(st)
        return np.where(never, dur, st), never

    # distributions per law variant
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.2))
    panels = [
        ("settling time (s)", lambda rs: settle(rs)[0], False),
        ("final error norm |f - f*|", lambda rs: np.array([_num(r["error_norm_final"]) for r in rs]), True),
        ("peak command speed (m/s)", lambda rs: np.array([_num(r["peak_command_speed"]) for r in rs]), False),
        ("chattering (m/s²)", lambda rs: np.array([_num(r["chattering"]) for r in rs]), True),
    ]
    for ax, (label, get, logy) in zip(axes, panels):
        data, ticks = [], []
        for law in laws:
            rs = [r for r in ok if r["law"] == law]
            data.append(get(rs))
            n_never = int(settle(rs)[1].sum())
            ticks.append(f"{law}\n(n={len(rs)}"
                         + (f", {n_never} never" if n_never and "settling" in label else "") + ")")
        bp = ax.boxplot(data, showfliers=False, patch_artist=True)
        for patch, law in zip(bp["boxes"], laws):
            patch.set_facecolor(LAW_COLOR.get(law, "tab:gray"))
            patch.set_alpha(0.35)
        rng = np.random.default_rng(0)
        for k, (d, law) in enumerate(zip(data, laws)):
            ax.scatter(k + 1 + rng.uniform(-0.12, 0.12, d.size), d, s=10, color=LAW_COLOR.get(law, "tab:gray"),
                       zorder=3)
        ax.set_xticks(range(1, len(laws) + 1), ticks, fontsize=8)
        ax.set_title(label, fontsize=10)
        if logy:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{name}: distributions per law variant ({len(ok)} runs, {len(rows) - len(ok)} failed)")
    fig.tight_layout()
    p = sweep_dir / "sweep_by_law.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)

    varied = []
    for a in PLOT_AXES:
        vals = {r[a] for r in ok if r.get(a, "") != ""}
        if len(vals) > 1:
            varied.append(a)
    if "disturbance_magnitude" in varied and "disturbance_norm_max" in varied:
        varied.remove("disturbance_norm_max")
    for a in varied:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
        for law in laws:
            rs = [r for r in ok if r["law"] == law]
            x = np.array([_num(r[a]) for r in rs])
            st, never = settle(rs)
            c = LAW_COLOR.get(law, "tab:gray")
            ax1.scatter(x[~never], st[~never], s=14, color=c, label=law)
            if never.any():
                ax1.scatter(x[never], st[never], s=30, color=c, marker="x", label=f"{law}: never settled")
            ax2.scatter(x, [_num(r["error_norm_final"]) for r in rs], s=14, color=c, label=law)
        ax1.set_ylabel("settling time (s)  (x: never, drawn at the duration)")
        ax2.set_ylabel("final error norm |f - f*|")
        ax2.set_yscale("log")
        for ax in (ax1, ax2):
            ax.set_xlabel(LABELS.get(a, a))
            ax.grid(alpha=0.3)
        ax1.legend(fontsize=8)
        fig.suptitle(f"{name}: against {LABELS.get(a, a)}")
        fig.tight_layout()
        p = sweep_dir / f"sweep_vs_{a}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written
