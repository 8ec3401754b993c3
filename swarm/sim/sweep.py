"""Parameter sweeps: many runs of one base scenario (kinematic or quadrotor model), one CSV row per run.

A sweep file (schema in docs/sweeps.md) names a base scenario and the axes to vary: named law
``variants``, a cartesian ``grid`` and seeded ``random`` draws, crossed with each other and with
``repeats``. :func:`load_sweep` validates it and expands it into :class:`RunSpec` objects, each
with a deterministic ``run_id`` (a hash of its resolved parameters and of the base scenario), so
a sweep is reproducible and resumable. :func:`execute_run` runs one spec and never raises: an
invalid parameter set or a geometry fault becomes a row with a ``failure`` reason.
:func:`run_sweep` runs the specs on local processes or on a Dask cluster and appends rows to
DIR/sweep.csv as they finish.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from swarm.config.formation import parse_control, parse_formation, parse_leaders_motion
from swarm.config.scenario import Scenario, load_scenario
from swarm.config.schema import Ctx, check_keys, load_yaml
from swarm.config.simulation import MODELS, parse_simulation
from swarm.core.metrics import error_metrics
from swarm.errors import ConfigError, GeometryFault, UserError

#: Axes a sweep may vary, with their kind.
FLOAT_AXES = ("kp", "ke", "alpha", "rho", "disturbance_magnitude", "initial_std")
SEED_AXES = ("disturbance_seed", "initial_seed", "frames_seed")
AXES = FLOAT_AXES + SEED_AXES + ("disturbance_direction", "model")
SEED_MAX = 2**31 - 1

PARAM_COLUMNS = [
    "run_id", "sweep", "variant", "law", "draw", "repeat", "model", "duration", "dt",
    "kp", "ke", "alpha", "rho", "disturbance_magnitude", "disturbance_direction", "disturbance_seed",
    "initial_std", "initial_seed", "frames_seed",
]
METRIC_COLUMNS = [
    "disturbance_norm_max", "error_norm_initial", "error_norm_final", "edge_length_error_final",
    "settling_time_s", "peak_command_speed", "chattering", "estimate_error_final", "steps",
    "failure", "wall_time_s",
]
COLUMNS = PARAM_COLUMNS + METRIC_COLUMNS
CSV_NAME = "sweep.csv"
META_NAME = "sweep.json"


def law_class(alpha: float, ke: float) -> str:
    """The law variant a run belongs to: the FTISS law or one of the paper's two baselines."""
    if ke == 0:
        return "ke=0"
    if alpha == 1:
        return "alpha=1"
    return "FTISS alpha<1"


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs (picklable, no file access): the base scenario's raw YAML too."""

    run_id: str
    params: dict[str, Any]  # the PARAM_COLUMNS values except run_id
    base_raw: dict[str, Any] = field(repr=False, compare=False)
    base_label: str = ""
    sample_dt: float | None = None


@dataclass
class Sweep:
    name: str
    path: Path
    base_path: Path
    runs: list[RunSpec]
    dimension: int


# --- loading -----------------------------------------------------------------------------


def _check_axis_value(ctx: Ctx, where: str, axis: str, v: Any, dim: int) -> Any:
    """Validate one concrete value of an axis (types only; ranges are checked per run)."""
    if axis in FLOAT_AXES:
        if v is None and axis == "disturbance_magnitude":
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise ctx.fail(where, f"expected a finite number, got {v!r}")
        if axis in ("initial_std", "disturbance_magnitude") and v < 0:
            raise ctx.fail(where, f"must be >= 0, got {v!r}")
        return float(v)
    if axis in SEED_AXES:
        if v is None and axis == "frames_seed":
            return None
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= SEED_MAX:
            raise ctx.fail(where, f"expected an integer seed in [0, {SEED_MAX}], got {v!r}")
        return int(v)
    if axis == "model":
        if v not in MODELS:
            raise ctx.fail(where, f"unknown model {v!r} (known: {', '.join(MODELS)})")
        return v
    # disturbance_direction
    if v in ("base", "random"):
        return v
    if isinstance(v, (list, tuple)) and len(v) == 3 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v
    ):
        vec = [float(x) for x in v]
        if not math.isfinite(sum(vec)) or math.hypot(*vec) == 0:
            raise ctx.fail(where, f"a direction must be a finite non-zero vector, got {v!r}")
        if dim == 2 and vec[2] != 0:
            raise ctx.fail(where, "a 2D formation has no vertical motion: z must be 0")
        return vec
    raise ctx.fail(where, f"expected base, random or a vector [x, y, z], got {v!r}")


def _check_axes(ctx: Ctx, where: str, obj: Any, extra: set[str] = frozenset()) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise ctx.fail(where, f"expected a mapping, got {type(obj).__name__}")
    out = {}
    for k, v in obj.items():
        k = str(k)
        if k not in AXES and k not in extra:
            raise ctx.fail(f"{where}.{k}", f"unknown axis (allowed: {', '.join(sorted(set(AXES) | extra))})")
        out[k] = v
    return out


DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")


def _check_distribution(ctx: Ctx, where: str, axis: str, v: Any, dim: int) -> tuple[str, Any]:
    """A random-block entry: a constant, ``random`` (seeds, direction) or {uniform|loguniform|normal|choice: ...}."""
    if v == "random" and axis == "disturbance_direction":
        return ("const", "random")  # the direction itself is drawn per follower from disturbance_seed
    if v == "random" and axis in SEED_AXES:
        return ("random", None)
    if isinstance(v, dict):
        if len(v) != 1 or str(next(iter(v))) not in DISTRIBUTIONS:
            raise ctx.fail(where, f"expected one of {', '.join(DISTRIBUTIONS)} as the only key, got {v!r}")
        kind, arg = str(next(iter(v))), next(iter(v.values()))
        if kind == "choice":
            if not isinstance(arg, list) or not arg:
                raise ctx.fail(f"{where}.choice", "expected a non-empty list of values")
            return ("choice", [_check_axis_value(ctx, f"{where}.choice[{k}]", axis, x, dim) for k, x in enumerate(arg)])
        if axis not in FLOAT_AXES:
            raise ctx.fail(where, f"{kind} draws numbers: use choice or random for {axis}")
        if not isinstance(arg, list) or len(arg) != 2:
            raise ctx.fail(f"{where}.{kind}", f"expected [low, high] (normal: [mean, std]), got {arg!r}")
        a, b = (_check_axis_value(ctx, f"{where}.{kind}[{k}]", "kp", x, dim) for k, x in enumerate(arg))
        if kind in ("uniform", "loguniform") and not a < b:
            raise ctx.fail(f"{where}.{kind}", f"low must be < high, got {arg!r}")
        if kind == "loguniform" and a <= 0:
            raise ctx.fail(f"{where}.{kind}", f"low must be > 0, got {arg!r}")
        if kind == "normal" and b < 0:
            raise ctx.fail(f"{where}.{kind}", f"std must be >= 0, got {arg!r}")
        return (kind, (a, b))
    return ("const", _check_axis_value(ctx, where, axis, v, dim))


def _draw(rng: np.random.Generator, kind: str, arg: Any) -> Any:
    if kind == "const":
        return arg
    if kind == "random":
        return int(rng.integers(0, SEED_MAX))
    if kind == "choice":
        return arg[int(rng.integers(0, len(arg)))]
    a, b = arg
    if kind == "uniform":
        return float(rng.uniform(a, b))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(a), math.log(b))))
    return float(rng.normal(a, b))  # normal


def _run_id(params: dict[str, Any], base_raw: dict[str, Any], sample_dt: float | None) -> str:
    key = {k: v for k, v in params.items() if k != "sweep"}
    blob = json.dumps({"params": key, "base": base_raw, "sample_dt": sample_dt}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file and expand it into its runs (ConfigError on any problem)."""
    path = Path(path)
    ctx = Ctx(path)
    raw = load_yaml(path)
    if raw is None:
        raise ctx.fail("top level", "the file is empty")
    top = check_keys(
        ctx, "top level", raw, {"base"},
        {"name", "model", "duration", "dt", "sample_dt", "repeats", "fixed", "variants", "grid", "random"},
    )
    name = str(top.get("name", path.stem)).strip()
    if not name:
        raise ctx.fail("name", "expected a non-empty string")
    model = top.get("model", None)
    if model is not None and model not in MODELS:
        raise ctx.fail("model", f"unknown model {model!r} (known: {', '.join(MODELS)})")
    if not isinstance(top["base"], str) or not top["base"].strip():
        raise ctx.fail("base", f"expected a path to a scenario file, got {top['base']!r}")
    base_path = (path.parent / top["base"]).resolve()
    if not base_path.is_file():
        raise ctx.fail("base", f"no such scenario file {base_path}")
    base = load_scenario(base_path, require_simulation=True)
    dim = base.formation.dimension
    base_raw = base.raw
    sim = base.simulation

    def pos(key: str, default: float | None) -> float | None:
        if key not in top:
            return default
        v = top[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or not math.isfinite(v):
            raise ctx.fail(key, f"must be a number > 0, got {v!r}")
        return float(v)

    duration = pos("duration", sim.duration)
    dt = pos("dt", sim.dt)
    if dt > duration:
        raise ctx.fail("dt", f"dt {dt} is longer than the duration {duration}")
    sample_dt = pos("sample_dt", dt)
    repeats = top.get("repeats", 1)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ctx.fail("repeats", f"expected an integer >= 1, got {repeats!r}")

    owner: dict[str, str] = {}
    if model is not None:
        owner["model"] = "model (top level)"

    def claim(axis: str, where: str) -> None:
        if axis in owner and owner[axis] != where.split(".")[0]:
            if owner[axis] == "model (top level)":
                raise ctx.fail(where, "model is already set by the top-level model key: "
                                      "each axis is set in one place only")
            raise ctx.fail(where, f"{axis} is already set in {owner[axis]}: each axis is set in one place only")
        owner[axis] = where.split(".")[0]

    fixed = {}
    for k, v in _check_axes(ctx, "fixed", top.get("fixed", {}) or {}).items():
        claim(k, f"fixed.{k}")
        fixed[k] = _check_axis_value(ctx, f"fixed.{k}", k, v, dim)

    variants: list[tuple[str, dict[str, Any]]] = [("", {})]
    if "variants" in top:
        vs = top["variants"]
        if not isinstance(vs, dict) or not vs:
            raise ctx.fail("variants", "expected a non-empty mapping {name: {axis: value}}")
        variants = []
        for vname, body in vs.items():
            where = f"variants.{vname}"
            vals = {}
            for k, v in _check_axes(ctx, where, body if body is not None else {}).items():
                claim(k, f"variants.{k}")
                vals[k] = _check_axis_value(ctx, f"{where}.{k}", k, v, dim)
            variants.append((str(vname), vals))

    grid_axes: list[tuple[str, list[Any]]] = []
    for k, v in _check_axes(ctx, "grid", top.get("grid", {}) or {}).items():
        claim(k, f"grid.{k}")
        if not isinstance(v, list) or not v:
            raise ctx.fail(f"grid.{k}", f"expected a non-empty list of values, got {v!r}")
        grid_axes.append((k, [_check_axis_value(ctx, f"grid.{k}[{i}]", k, x, dim) for i, x in enumerate(v)]))

    n_draws, draws_seed, dists = 0, 0, {}
    if "random" in top:
        rb = _check_axes(ctx, "random", top["random"], {"n", "seed"})
        if "n" not in rb:
            raise ctx.fail("random", "missing key(s) n")
        n_draws = rb.pop("n")
        if isinstance(n_draws, bool) or not isinstance(n_draws, int) or n_draws < 1:
            raise ctx.fail("random.n", f"expected an integer >= 1, got {n_draws!r}")
        draws_seed = rb.pop("seed", 0)
        if isinstance(draws_seed, bool) or not isinstance(draws_seed, int) or draws_seed < 0:
            raise ctx.fail("random.seed", f"expected a non-negative integer, got {draws_seed!r}")
        for k, v in rb.items():
            claim(k, f"random.{k}")
            dists[k] = _check_distribution(ctx, f"random.{k}", k, v, dim)
        # random directions and perturbations get their own seed per draw, unless set elsewhere
        if "disturbance_direction" in owner and "disturbance_seed" not in owner:
            dists["disturbance_seed"] = ("random", None)
        if "initial_std" in owner and "initial_seed" not in owner:
            dists["initial_seed"] = ("random", None)

    draws: list[tuple[int | None, dict[str, Any]]] = [(None, {})]
    if n_draws:
        draws = []
        for k in range(n_draws):
            rng = np.random.default_rng([draws_seed, k])
            # one stream per draw, axes in a fixed (sorted) order: adding draws keeps earlier ones
            draws.append((k, {a: _draw(rng, *dists[a]) for a in sorted(dists)}))

    c = base.control
    defaults = {
        "kp": c.kp, "ke": c.ke, "alpha": c.alpha, "rho": base.formation.rho,
        "disturbance_magnitude": None, "disturbance_direction": "base", "disturbance_seed": 0,
        "initial_std": 0.0, "initial_seed": 0, "frames_seed": None,
        "model": model if model is not None else sim.model,
    }
    runs: list[RunSpec] = []
    grid_names = [a for a, _ in grid_axes]
    for (vname, vvals), point, (draw, dvals), rep in itertools.product(
        variants, itertools.product(*[vals for _, vals in grid_axes]), draws, range(repeats)
    ):
        p = dict(defaults)
        p.update(fixed)
        p.update(vvals)
        p.update(dict(zip(grid_names, point)))
        p.update(dvals)
        params = {
            "sweep": name, "variant": vname, "law": law_class(p["alpha"], p["ke"]), "draw": draw, "repeat": rep,
            "model": p["model"], "duration": duration, "dt": dt,
        }
        params.update({a: p[a] for a in PARAM_COLUMNS if a in p})
        rid = _run_id(params, base_raw, sample_dt)
        runs.append(RunSpec(run_id=rid, params=params, base_raw=base_raw, base_label=str(base_path),
                            sample_dt=sample_dt))
    seen: dict[str, int] = {}
    for k, r in enumerate(runs):
        if r.run_id in seen:
            raise ctx.fail("top level",
                           f"runs {seen[r.run_id]} and {k} have identical parameters (a repeated grid value?)")
        seen[r.run_id] = k
    return Sweep(name=name, path=path, base_path=base_path, runs=runs, dimension=dim)


# --- one run -----------------------------------------------------------------------------


def _unit(rng: np.random.Generator, dim: int) -> np.ndarray:
    if dim == 2:
        a = rng.uniform(0, 2 * np.pi)
        return np.array([np.cos(a), np.sin(a), 0.0])
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def build_scenario(spec: RunSpec) -> Scenario:
    """The scenario of one run: the base with the run's parameters (ConfigError if invalid)."""
    p = spec.params
    raw = copy.deepcopy(spec.base_raw)
    ctx = Ctx(f"{spec.base_label} [run {spec.run_id}]")
    raw["formation"] = dict(raw["formation"], rho=p["rho"])
    formation = parse_formation(ctx, raw["formation"])
    raw["control"] = dict(raw["control"], kp=p["kp"], ke=p["ke"], alpha=p["alpha"])
    control = parse_control(ctx, raw["control"])
    motion = parse_leaders_motion(ctx, raw.get("leaders_motion"))
    rs = dict(raw["simulation"], duration=p["duration"], dt=p["dt"], model=p.get("model", "kinematic"))
    if spec.sample_dt is not None:
        rs["sample_dt"] = spec.sample_dt
    if p["frames_seed"] is not None:
        # random_yaw in the base stays yaw-only, so both models of a model axis get the same frames
        spec_frames = "random_yaw" if raw["simulation"].get("local_frames") == "random_yaw" else "random"
        rs["local_frames"], rs["seed"] = spec_frames, p["frames_seed"]
    if rs["model"] == "quadrotor" and p.get("repeat"):
        # repeats of a quadrotor run draw other turbulence and measurement noise (kinematic runs have none)
        q = dict(rs.get("quadrotor") or {})
        seed = q.get("seed", 0)
        if isinstance(seed, int) and not isinstance(seed, bool):
            q["seed"] = seed + int(p["repeat"])
        rs["quadrotor"] = q
    base_sim = parse_simulation(ctx, rs, formation)
    ids, d, fol = formation.ids, formation.dimension, formation.followers
    if p["initial_std"] > 0:
        rng = np.random.default_rng(p["initial_seed"])
        init = base_sim.initial.copy()
        init[fol, :d] += rng.normal(scale=p["initial_std"], size=(len(fol), d))
        rs["initial"] = {ids[k]: [float(x) for x in init[k]] for k in range(formation.n)}
    if p["disturbance_magnitude"] is not None or p["disturbance_direction"] != "base":
        rng = np.random.default_rng(p["disturbance_seed"])
        dist = {}
        for i in fol:
            w0 = base_sim.disturbance[i]
            mag = float(np.linalg.norm(w0)) if p["disturbance_magnitude"] is None else p["disturbance_magnitude"]
            direction = p["disturbance_direction"]
            if direction == "base":
                if np.linalg.norm(w0) == 0:
                    if mag == 0:
                        continue
                    raise ctx.fail(f"simulation.disturbance.{ids[i]}",
                                   "direction base: the base has no disturbance here")
                u = w0 / np.linalg.norm(w0)
            elif direction == "random":
                u = _unit(rng, d)
            else:
                u = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
            dist[ids[i]] = [float(x) for x in mag * u]
        rs["disturbance"] = dist
    sim = parse_simulation(ctx, rs, formation)
    raw["simulation"] = rs
    return Scenario(
        name=f"{raw.get('name', 'run')}[{spec.run_id}]", path=Path(spec.base_label), formation=formation,
        control=control, leaders_motion=motion, simulation=sim, raw=raw,
    )


def metrics(scenario: Scenario, res) -> dict[str, Any]:
    """The per-run figures of merit (see docs/sweeps.md for their definitions)."""
    from swarm.sim.kinematic import total_disturbance_local

    f, sim = scenario.formation, scenario.simulation
    norm = np.linalg.norm(res.errors, axis=1)
    speed = np.linalg.norm(res.u, axis=2)  # (T, n_f)
    t = res.t
    half = t >= t[-1] / 2
    k0 = int(np.argmax(half))
    du = np.linalg.norm(np.diff(res.u[k0:], axis=0), axis=2)  # (T', n_f)
    span = float(t[-1] - t[k0])
    chatter = float(du.sum() / (len(f.followers) * span)) if span > 0 else float("nan")
    total = total_disturbance_local(scenario, res.local_frames, float(t[-1]))
    est = float(np.linalg.norm(res.w_hat[-1] - total, axis=1).max())
    out = {
        "disturbance_norm_max": float(np.linalg.norm(sim.disturbance, axis=1).max()),
        **error_metrics(t, norm),
        "edge_length_error_final": float(np.abs(res.errors[-1]).max() * f.rho),
        "peak_command_speed": float(speed.max()),
        "chattering": chatter,
        "estimate_error_final": est,
        "steps": int(res.steps),
    }
    if not all(math.isfinite(v) for v in out.values() if isinstance(v, float)):
        out["failure"] = "non-finite result"
    return out


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Run one spec; always returns a full row (failures recorded in ``failure``), never raises."""
    from swarm.sim import kinematic
    from swarm.sim import quadrotor

    t0 = time.perf_counter()
    row: dict[str, Any] = {c: None for c in COLUMNS}
    row.update(spec.params)
    row["run_id"] = spec.run_id
    try:
        scenario = build_scenario(spec)
        sim = scenario.simulation
        if sim is not None:
            row["disturbance_norm_max"] = float(np.linalg.norm(sim.disturbance, axis=1).max())
        if sim.model == "quadrotor":
            res = quadrotor.simulate_quadrotor(scenario, progress=False)
        else:
            res = kinematic.simulate(scenario, progress=False)
        row.update(metrics(scenario, res))
    except ConfigError as exc:
        row["failure"] = f"invalid: {exc}"
    except GeometryFault as exc:
        row["failure"] = f"geometry fault: {exc}"
    except quadrotor.FlightFault as exc:
        row["failure"] = f"crash: {exc}"
    except Exception as exc:  # noqa: BLE001 - a sweep records every failure and goes on
        row["failure"] = f"error: {type(exc).__name__}: {exc}"
    if row["failure"]:
        row["failure"] = " ".join(str(row["failure"]).split())
    row["wall_time_s"] = time.perf_counter() - t0
    return row


# --- the table ---------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return " ".join(repr(float(x)) for x in v)
    return str(v)


def read_table(path: Path) -> list[dict[str, str]]:
    """The rows of a sweep.csv as strings (a truncated last line, from a killed sweep, is dropped)."""
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [r for r in rows if None not in r and all(v is not None for v in r.values())]


def _prepare_table(path: Path) -> set[str]:
    """Create sweep.csv with its header or check an existing one; return the finished run ids."""
    if not path.exists() or path.stat().st_size == 0:
        with open(path, "w", newline="") as fh:
            csv.writer(fh).writerow(COLUMNS)
        return set()
    data = path.read_bytes()
    if not data.endswith(b"\n"):  # a sweep killed mid-line: drop the partial row
        with open(path, "r+b") as fh:
            fh.truncate(data.rfind(b"\n") + 1)
    with open(path, newline="") as fh:
        header = next(csv.reader(fh), None)
    if header != COLUMNS:
        raise UserError(f"{path}: its header is not a sweep table of this version (columns differ); use a new --out")
    return {r["run_id"] for r in read_table(path)}


def write_parquet(out: Path) -> Path | None:
    """DIR/sweep.parquet from DIR/sweep.csv when pyarrow is installed; None (silently) otherwise."""
    try:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq
    except ImportError:
        return None
    table = pacsv.read_csv(out / CSV_NAME)
    pq.write_table(table, out / "sweep.parquet")
    return out / "sweep.parquet"


# --- running -----------------------------------------------------------------------------


class Progress:
    """One progress line on stderr: rewritten in place on a terminal, every few seconds otherwise."""

    def __init__(self, name: str, total: int, skipped: int, stream=None, enabled: bool = True):
        self.name, self.total, self.skipped = name, total, skipped
        self.done = self.failed = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, failed: bool, final: bool = False) -> None:
        if not final:
            self.done += 1
            self.failed += int(failed)
        if not self.enabled:
            return
        now = time.perf_counter()
        if not final and now - self.last < (0.2 if self.tty else 5.0) and self.done < self.total:
            return
        self.last = now
        el = now - self.t0
        rate = self.done / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        msg = (
            f"sweep {self.name}: {self.done}/{self.total} runs ({self.failed} failed"
            f"{f', {self.skipped} already done' if self.skipped else ''}), {rate:.2f} runs/s, "
            f"{'ETA ' + format(eta, '.0f') + ' s' if self.done < self.total else f'{el:.1f} s'}"
        )
        print(("\r" + msg) if self.tty else msg, end="" if self.tty and not final else "\n", file=self.stream,
              flush=True)


def _iter_local(specs: list[RunSpec], workers: int) -> Iterable[dict[str, Any]]:
    if workers == 1:
        for s in specs:
            yield execute_run(s)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=workers) as pool:
        futs = [pool.submit(execute_run, s) for s in specs]
        try:
            for fut in as_completed(futs):
                yield fut.result()
        finally:
            for fut in futs:
                fut.cancel()


def _iter_dask(specs: list[RunSpec], scheduler: Any) -> Iterable[dict[str, Any]]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs Dask: pip install 'dask[distributed]'") from None
    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as exc:
            raise UserError(f"cannot connect to the Dask scheduler {scheduler}: {exc}") from None
    else:
        client = scheduler
    try:
        futs = [client.submit(execute_run, s, key=f"swarm-run-{s.run_id}", pure=False) for s in specs]
        try:
            for fut in as_completed(futs):
                yield fut.result()
        finally:
            client.cancel(futs)
    finally:
        if own:
            client.close()


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    workers: int | None = None,
    scheduler: Any = None,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, int]:
    """Run the sweep's runs not yet in DIR/sweep.csv; append each row as it finishes.

    ``scheduler``: a Dask address (``tcp://host:port``) or a ``distributed.Client``; None runs on
    ``workers`` local processes (default os.cpu_count(); 1 runs in this process).
    Returns counts: total, skipped (already done), ran, failed.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / META_NAME
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text()).get("name")
        except (OSError, ValueError):
            old = None
        if old is not None and old != sweep.name:
            raise UserError(f"{out} holds sweep {old!r}, not {sweep.name!r}: use another --out")
    meta_path.write_text(json.dumps({
        "name": sweep.name, "sweep_file": str(sweep.path.resolve()), "base": str(sweep.base_path),
        "runs": len(sweep.runs), "dimension": sweep.dimension,
    }, indent=2) + "\n")
    table = out / CSV_NAME
    done = _prepare_table(table)
    todo = [s for s in sweep.runs if s.run_id not in done]
    skipped = len(sweep.runs) - len(todo)
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    prog = Progress(sweep.name, len(todo), skipped, enabled=progress)
    failed = 0
    rows = _iter_dask(todo, scheduler) if scheduler is not None else _iter_local(todo, min(workers, max(1, len(todo))))
    with open(table, "a", newline="") as fh:
        w = csv.writer(fh)
        for row in rows:
            w.writerow([_fmt(row.get(c)) for c in COLUMNS])
            fh.flush()
            failed += int(bool(row.get("failure")))
            prog.update(bool(row.get("failure")))
            if on_row is not None:
                on_row(row)
    if progress and not todo:
        print(f"sweep {sweep.name}: all {skipped} runs already done", file=sys.stderr)
    write_parquet(out)
    return {"total": len(sweep.runs), "skipped": skipped, "ran": len(todo), "failed": failed}
