"""Scenario files: load, validate, and turn into dataclasses.

Every rejection is a :class:`~swarm.errors.ConfigError` with one line naming the file and the
field (``formation.edges[3]``) and what is wrong. The loader is extensible: later parts of the
ground station register their own top-level sections with :func:`register_section`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from swarm.errors import ConfigError
from swarm.core.formation import Formation, complete_edges, edge_lengths, realize_distances, rigidity_report
from swarm.core.rotations import quat_normalize, random_quats

#: Leaders' initial positions must realise the desired leader-leader distances within
#: LEADER_TOL_ABS + LEADER_TOL_REL * l* (metres): the law never acts on those edges.
LEADER_TOL_ABS = 1e-3
LEADER_TOL_REL = 1e-3
#: Two agents closer than this (metres) count as coincident.
COINCIDENT_TOL = 1e-6
#: Distances no configuration realises: max edge-length residual above this (metres).
REALIZE_TOL = 1e-6


@dataclass(frozen=True)
class ControlGains:
    """Gains of the FTISS law (eq. 18). alpha = 1 and ke = 0 are the paper's baselines."""

    kp: float
    ke: float
    alpha: float
    v_max: float | None = None  # optional command limit (m/s), used when flying


@dataclass(frozen=True)
class LeaderSegment:
    t_from: float
    velocity: np.ndarray  # (3,) world frame, m/s


MODELS = ("kinematic", "quadrotor")


@dataclass(frozen=True)
class QuadrotorConfig:
    """`simulation.quadrotor`: settings of the quadrotor model (swarm/quadrotor.py, docs/sweeps.md).

    Ignored by the kinematic model, so one scenario file serves both models.
    """

    control_rate: float = 100.0  # Hz: the ground-station law's rate
    floor: float = -1.0  # z of the floor in the scenario's frame (m)
    settle_time: float = 5.0  # s of position hold before t = 0 (trims the onboard integrators)
    airframe: str = "crazyflie21"  # sitl/airframes name or a YAML path
    gains: str = "crazyflie21_pid"
    velocity_integral_xy: bool = True  # the onboard velocity loop's integral terms (firmware: on)
    velocity_integral_z: bool = True
    leader_kp: float = 2.0  # 1/s, leaders' P term on their planned trajectory
    altitude_kp: float = 2.0  # 1/s, the altitude loop of 2D formations
    position_noise: float = 0.0  # m, std per axis of the positions the ground station measures
    seed: int = 0  # turbulence and measurement noise
    wind: Any = None  # sitl.config.WindConfig (gust times in scenario time), or None: still air


@dataclass(frozen=True)
class SimulationConfig:
    model: str
    duration: float
    dt: float  # kinematic: Euler step; quadrotor: physics step
    initial: np.ndarray  # (n, 3) world positions
    disturbance: np.ndarray  # (n, 3) world frame, m/s (zero rows for leaders)
    local_frames: np.ndarray  # (n, 4) quaternions local -> world (identity for leaders)
    local_frames_spec: Any
    seed: int
    sample_dt: float = 0.01
    quadrotor: QuadrotorConfig = field(default_factory=QuadrotorConfig)


@dataclass
class Scenario:
    name: str
    path: Path
    formation: Formation
    control: ControlGains
    leaders_motion: list[LeaderSegment]
    simulation: SimulationConfig | None
    sections: dict[str, Any] = field(default_factory=dict)  # registered extension sections
    raw: dict[str, Any] = field(default_factory=dict)

    def leader_velocity(self, t: float) -> np.ndarray:
        """The leaders' common planned velocity at time t (piecewise constant, world frame)."""
        v = np.zeros(3)
        for seg in self.leaders_motion:
            if t >= seg.t_from:
                v = seg.velocity
        return v


# --- extension sections -------------------------------------------------------------------

_SECTIONS: dict[str, Callable[[Any, "Ctx", dict[str, Any]], Any]] = {}


def register_section(name: str, parser: Callable[[Any, "Ctx", dict[str, Any]], Any]) -> None:
    """Let a later module own a top-level section; ``parser(value, ctx, raw)`` returns its object."""
    _SECTIONS[name] = parser


# --- helpers ------------------------------------------------------------------------------


class Ctx:
    """Where we are in the file, for error messages."""

    def __init__(self, path: Path | str):
        self.path = str(path)

    def fail(self, where: str, what: str) -> ConfigError:
        return ConfigError(f"{self.path}: {where}: {what}")


def check_keys(ctx: Ctx, where: str, obj: Any, required: set[str], optional: set[str] = frozenset()) -> dict:
    if not isinstance(obj, dict):
        raise ctx.fail(where, f"expected a mapping, got {type(obj).__name__}")
    keys = {str(k) for k in obj}
    unknown = sorted(keys - required - set(optional))
    if unknown:
        allowed = ", ".join(sorted(required | set(optional)))
        raise ctx.fail(where, f"unknown key(s) {', '.join(unknown)} (allowed: {allowed})")
    missing = sorted(required - keys)
    if missing:
        raise ctx.fail(where, f"missing key(s) {', '.join(missing)}")
    return {str(k): v for k, v in obj.items()}


def as_float(ctx: Ctx, where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ctx.fail(where, f"expected a number, got {v!r}")
    x = float(v)
    if not np.isfinite(x):
        raise ctx.fail(where, f"expected a finite number, got {v!r}")
    return x


def positive(ctx: Ctx, where: str, v: Any) -> float:
    x = as_float(ctx, where, v)
    if x <= 0:
        raise ctx.fail(where, f"must be > 0, got {v!r}")
    return x


def as_vector(ctx: Ctx, where: str, v: Any, sizes: tuple[int, ...] = (3,)) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) not in sizes:
        raise ctx.fail(where, f"expected a list of {' or '.join(map(str, sizes))} numbers, got {v!r}")
    return np.array([as_float(ctx, f"{where}[{k}]", x) for k, x in enumerate(v)])


def agent_id(ctx: Ctx, where: str, v: Any) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, str)) or (isinstance(v, str) and not v.strip()):
        raise ctx.fail(where, f"agent ids are integers or names, got {v!r}")
    return str(v).strip()


def _load_yaml(path: Path) -> Any:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        if mark is not None:
            raise ConfigError(f"{path}:{mark.line + 1}:{mark.column + 1}: YAML syntax error: {problem}") from None
        raise ConfigError(f"{path}: YAML syntax error: {problem}") from None


# --- the sections -------------------------------------------------------------------------

TOP_REQUIRED = {"name", "formation", "control"}
TOP_OPTIONAL = {"leaders_motion", "simulation"}


def load_scenario(path: str | Path, *, require_simulation: bool = False) -> Scenario:
    """Read and validate a scenario file; raise ConfigError with one clear line on any problem."""
    path = Path(path)
    ctx = Ctx(path)
    raw = _load_yaml(path)
    if raw is None:
        raise ctx.fail("top level", "the file is empty")
    top = check_keys(ctx, "top level", raw, TOP_REQUIRED, TOP_OPTIONAL | set(_SECTIONS))
    name = top["name"]
    if not isinstance(name, (str, int)) or not str(name).strip():
        raise ctx.fail("name", f"expected a non-empty string, got {name!r}")
    formation = parse_formation(ctx, top["formation"])
    control = parse_control(ctx, top["control"])
    motion = parse_leaders_motion(ctx, top.get("leaders_motion"))
    if formation.dimension == 2:
        for k, seg in enumerate(motion):
            if seg.velocity[2] != 0:
                raise ctx.fail(f"leaders_motion[{k}].velocity", "a 2D formation has no vertical motion: z must be 0")
    sim = None
    if "simulation" in top:
        sim = parse_simulation(ctx, top["simulation"], formation)
    elif require_simulation:
        raise ctx.fail("top level", "missing key(s) simulation")
    scenario = Scenario(
        name=str(name), path=path, formation=formation, control=control, leaders_motion=motion, simulation=sim, raw=top
    )
    for key, parser in _SECTIONS.items():
        if key in top:
            scenario.sections[key] = parser(top[key], ctx, top)
    return scenario


def parse_formation(ctx: Ctx, obj: Any) -> Formation:
    f = check_keys(ctx, "formation", obj, {"dimension", "rho", "agents", "leaders", "edges", "desired"})
    dim = f["dimension"]
    if dim not in (2, 3) or isinstance(dim, bool):
        raise ctx.fail("formation.dimension", f"must be 2 or 3, got {dim!r}")
    rho = positive(ctx, "formation.rho", f["rho"])

    agents = f["agents"]
    if not isinstance(agents, list) or not agents:
        raise ctx.fail("formation.agents", "expected a non-empty list of agent ids")
    ids = [agent_id(ctx, f"formation.agents[{k}]", a) for k, a in enumerate(agents)]
    seen: set[str] = set()
    for k, a in enumerate(ids):
        if a in seen:
            raise ctx.fail(f"formation.agents[{k}]", f"agent {a} is listed twice")
        seen.add(a)
    index = {a: k for k, a in enumerate(ids)}

    def lookup(where: str, v: Any) -> int:
        a = agent_id(ctx, where, v)
        if a not in index:
            raise ctx.fail(where, f"unknown agent {a} (agents: {', '.join(ids)})")
        return index[a]

    leaders_raw = f["leaders"]
    if not isinstance(leaders_raw, list):
        raise ctx.fail("formation.leaders", "expected a list of agent ids")
    leaders = [lookup(f"formation.leaders[{k}]", a) for k, a in enumerate(leaders_raw)]
    if len(set(leaders)) != len(leaders):
        raise ctx.fail("formation.leaders", "a leader is listed twice")
    if len(leaders) < 2:
        raise ctx.fail("formation.leaders", f"at least two leaders are needed, got {len(leaders)}")
    followers = [k for k in range(len(ids)) if k not in set(leaders)]
    if not followers:
        raise ctx.fail("formation.leaders", "every agent is a leader: there is no follower to control")

    e = f["edges"]
    if e == "complete":
        edges = complete_edges(len(ids))
    elif isinstance(e, list) and e:
        pairs = []
        seen_e: dict[frozenset, int] = {}
        for k, pair in enumerate(e):
            where = f"formation.edges[{k}]"
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise ctx.fail(where, f"expected a pair [i, j], got {pair!r}")
            i, j = lookup(where, pair[0]), lookup(where, pair[1])
            if i == j:
                raise ctx.fail(where, f"self-loop on agent {ids[i]}")
            key = frozenset((i, j))
            if key in seen_e:
                raise ctx.fail(where, f"duplicate edge {ids[i]}-{ids[j]} (same as formation.edges[{seen_e[key]}])")
            seen_e[key] = k
            pairs.append((i, j))
        edges = np.array(pairs, dtype=np.int64)
    else:
        raise ctx.fail("formation.edges", f"expected 'complete' or a non-empty list of pairs, got {e!r}")

    des = check_keys(ctx, "formation.desired", f["desired"], set(), {"shape", "distances"})
    if ("shape" in des) == ("distances" in des):
        raise ctx.fail("formation.desired", "give exactly one of shape or distances")
    if "shape" in des:
        shape_raw = des["shape"]
        if not isinstance(shape_raw, dict):
            raise ctx.fail("formation.desired.shape", "expected a mapping {agent id: position}")
        shape = np.zeros((len(ids), dim))
        given = set()
        for key, v in shape_raw.items():
            k = lookup(f"formation.desired.shape.{key}", key)
            vec = as_vector(ctx, f"formation.desired.shape.{key}", v, (2, 3) if dim == 2 else (3,))
            if dim == 2 and vec.size == 3 and abs(vec[2]) > 0:
                pass  # only the horizontal distances matter in 2D; the shape is projected
            shape[k] = vec[:dim]
            given.add(k)
        missing = [ids[k] for k in range(len(ids)) if k not in given]
        if missing:
            raise ctx.fail("formation.desired.shape", f"no position for agent(s) {', '.join(missing)}")
        _no_coincident(ctx, "formation.desired.shape", shape, ids)
        distances = edge_lengths(shape, edges)
    else:
        dist_raw = des["distances"]
        if not isinstance(dist_raw, dict):
            raise ctx.fail("formation.desired.distances", "expected a mapping {'i-j': distance}")
        table: dict[frozenset, float] = {}
        for key, v in dist_raw.items():
            where = f"formation.desired.distances.{key}"
            parts = str(key).split("-")
            if len(parts) != 2:
                raise ctx.fail(where, "keys are 'i-j' with two agent ids")
            i, j = lookup(where, parts[0]), lookup(where, parts[1])
            table[frozenset((i, j))] = positive(ctx, where, v)
        unknown = [k for k in table if k not in {frozenset(map(int, p)) for p in edges}]
        if unknown:
            i, j = sorted(unknown[0])
            raise ctx.fail("formation.desired.distances", f"{ids[i]}-{ids[j]} is not an edge of the graph")
        missing = [f"{ids[i]}-{ids[j]}" for i, j in edges if frozenset((int(i), int(j))) not in table]
        if missing:
            raise ctx.fail("formation.desired.distances", f"no distance for edge(s) {', '.join(missing)}")
        distances = np.array([table[frozenset((int(i), int(j)))] for i, j in edges])
        shape, residual = realize_distances(len(ids), dim, edges, distances)
        if residual > REALIZE_TOL * max(1.0, float(distances.max())):
            raise ctx.fail(
                "formation.desired.distances",
                f"no configuration in R^{dim} realises these distances (best least-squares residual {residual:.3g} m)",
            )

    if dim == 3:
        bad = np.flatnonzero(distances <= 2 * rho)
        if bad.size:
            k = int(bad[0])
            i, j = edges[k]
            raise ctx.fail(
                "formation.desired",
                f"edge {ids[i]}-{ids[j]}: desired distance {distances[k]:.4g} m must exceed 2 r_c = {2 * rho:.4g} m "
                "(the elevation angle must stay in (0, pi/3), eq. 8)",
            )

    formation = Formation(
        ids=tuple(ids),
        leaders=np.array(leaders, dtype=np.int64),
        followers=np.array(followers, dtype=np.int64),
        dimension=dim,
        rho=rho,
        edges=edges,
        desired_distances=distances,
        desired_shape=shape,
    )
    rep = rigidity_report(formation)
    if not rep.rigid:
        raise ctx.fail(
            "formation",
            f"the desired formation is not infinitesimally elevation-angle rigid: rank R_E = {rep.rank}, "
            f"Lemma 1 needs {rep.rank_required} (n={rep.n}, d={rep.d}, m={rep.m})",
        )
    return formation


def _no_coincident(ctx: Ctx, where: str, p: np.ndarray, ids: list[str]) -> None:
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    d[np.diag_indices(len(p))] = np.inf
    i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[i, j] < COINCIDENT_TOL:
        raise ctx.fail(where, f"agents {ids[min(i, j)]} and {ids[max(i, j)]} are at the same position")


def parse_control(ctx: Ctx, obj: Any) -> ControlGains:
    c = check_keys(ctx, "control", obj, {"kp", "ke", "alpha"}, {"v_max"})
    kp = positive(ctx, "control.kp", c["kp"])
    ke = as_float(ctx, "control.ke", c["ke"])
    if ke < 0:
        raise ctx.fail("control.ke", f"must be >= 0 (0 disables the disturbance estimate), got {c['ke']!r}")
    alpha = as_float(ctx, "control.alpha", c["alpha"])
    if not 0 < alpha <= 1:
        raise ctx.fail("control.alpha", f"must be in (0, 1] (1 is the linear baseline), got {c['alpha']!r}")
    v_max = c.get("v_max")
    if v_max is not None:
        v_max = positive(ctx, "control.v_max", v_max)
    return ControlGains(kp=kp, ke=ke, alpha=alpha, v_max=v_max)


def parse_leaders_motion(ctx: Ctx, obj: Any) -> list[LeaderSegment]:
    if obj is None:
        return []
    if not isinstance(obj, list):
        raise ctx.fail("leaders_motion", "expected a list of {from, velocity} segments")
    segs: list[LeaderSegment] = []
    for k, s in enumerate(obj):
        where = f"leaders_motion[{k}]"
        s = check_keys(ctx, where, s, {"from", "velocity"})
        t0 = as_float(ctx, f"{where}.from", s["from"])
        if t0 < 0:
            raise ctx.fail(f"{where}.from", f"must be >= 0, got {s['from']!r}")
        if segs and t0 <= segs[-1].t_from:
            raise ctx.fail(f"{where}.from", "segments must be in increasing time order")
        segs.append(LeaderSegment(t_from=t0, velocity=as_vector(ctx, f"{where}.velocity", s["velocity"])))
    return segs


def parse_simulation(ctx: Ctx, obj: Any, formation: Formation) -> SimulationConfig:
    s = check_keys(
        ctx,
        "simulation",
        obj,
        {"model", "duration", "dt", "initial"},
        {"disturbance", "local_frames", "seed", "sample_dt", "quadrotor"},
    )
    model = s["model"]
    if model not in MODELS:
        raise ctx.fail("simulation.model", f"unknown model {model!r} (known: {', '.join(MODELS)})")
    duration = positive(ctx, "simulation.duration", s["duration"])
    dt = positive(ctx, "simulation.dt", s["dt"])
    if dt > duration:
        raise ctx.fail("simulation.dt", f"dt {dt} is longer than the duration {duration}")
    if model == "quadrotor":
        # the physics step: the SITL's loops run every 10th / 2nd tick of a 1 kHz clock
        rate = 1.0 / dt
        if rate < 500.0 - 1e-6 or abs(rate / 500.0 - round(rate / 500.0)) > 1e-6:
            raise ctx.fail(
                "simulation.dt",
                f"the quadrotor model's physics step must be 1/(k 500 Hz), e.g. 0.001 (1 kHz), got {dt!r}",
            )
    sample_dt = positive(ctx, "simulation.sample_dt", s.get("sample_dt", 0.01))
    seed = s.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ctx.fail("simulation.seed", f"expected a non-negative integer, got {seed!r}")
    ids = list(formation.ids)
    index = {a: k for k, a in enumerate(ids)}
    n = len(ids)

    def per_agent(where: str, mapping: Any, size: tuple[int, ...]) -> dict[int, np.ndarray]:
        if not isinstance(mapping, dict):
            raise ctx.fail(where, "expected a mapping {agent id: vector}")
        out = {}
        for key, v in mapping.items():
            a = agent_id(ctx, f"{where}.{key}", key)
            if a not in index:
                raise ctx.fail(f"{where}.{key}", f"unknown agent {a} (agents: {', '.join(ids)})")
            out[index[a]] = as_vector(ctx, f"{where}.{key}", v, size)
        return out

    quad = _parse_quadrotor(ctx, s.get("quadrotor", {}), ids, index, 1.0 / dt if model == "quadrotor" else None)

    init = per_agent("simulation.initial", s["initial"], (2, 3) if formation.dimension == 2 else (3,))
    missing = [ids[k] for k in range(n) if k not in init]
    if missing:
        raise ctx.fail("simulation.initial", f"no initial position for agent(s) {', '.join(missing)}")
    initial = np.zeros((n, 3))
    for k, v in init.items():
        initial[k, : v.size] = v
    d = formation.dimension
    _no_coincident(ctx, "simulation.initial", initial[:, :d], ids)
    if model == "quadrotor":
        low = int(np.argmin(initial[:, 2]))
        if initial[low, 2] <= quad.floor:
            raise ctx.fail(
                f"simulation.initial.{ids[low]}",
                f"starts at z = {initial[low, 2]:.4g} m, not above the floor (simulation.quadrotor.floor = "
                f"{quad.floor:.4g} m): the quadrotor model starts every vehicle hovering",
            )

    # Leader-leader distances are never acted on by the law: the start must already realise them.
    lead = formation.leaders
    shape = formation.desired_shape
    for a_i, a in enumerate(lead):
        for b in lead[a_i + 1 :]:
            want = float(np.linalg.norm(shape[a] - shape[b]))
            have = float(np.linalg.norm(initial[a, :d] - initial[b, :d]))
            if abs(have - want) > LEADER_TOL_ABS + LEADER_TOL_REL * want:
                raise ctx.fail(
                    "simulation.initial",
                    f"leaders {ids[a]} and {ids[b]} start {have:.4g} m apart but the desired formation needs "
                    f"{want:.4g} m (tolerance {LEADER_TOL_ABS + LEADER_TOL_REL * want:.2g} m): the law never "
                    "moves leaders, so that error could never reach zero",
                )

    disturbance = np.zeros((n, 3))
    for k, v in per_agent("simulation.disturbance", s.get("disturbance", {}) or {}, (3,)).items():
        if k in set(lead.tolist()):
            raise ctx.fail(
                f"simulation.disturbance.{ids[k]}",
                "leaders follow their plan exactly in the kinematic model (eq. 29); disturbances act on followers",
            )
        disturbance[k] = v
    if d == 2 and np.any(disturbance[:, 2] != 0):
        k = int(np.flatnonzero(disturbance[:, 2])[0])
        raise ctx.fail(f"simulation.disturbance.{ids[k]}", "a 2D formation has no vertical motion: z must be 0")

    # Yaw-only frames: 2D formations, and quadrotors (a follower's frame is its heading frame).
    yaw_only = d == 2 or model == "quadrotor"
    spec = s.get("local_frames", "identity")
    frames = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    if spec == "identity":
        pass
    elif spec in ("random", "random_yaw"):
        rng = np.random.default_rng(seed)
        q = random_quats(rng, len(formation.followers), yaw_only=yaw_only or spec == "random_yaw")
        frames[formation.followers] = q
    elif isinstance(spec, dict):
        given = per_agent("simulation.local_frames", spec, (4,))
        for k, q in given.items():
            where = f"simulation.local_frames.{ids[k]}"
            norm = float(np.linalg.norm(q))
            if abs(norm - 1.0) > 1e-3:
                raise ctx.fail(where, f"quaternion [w, x, y, z] must have unit norm, got norm {norm:.4g}")
            q = quat_normalize(q)
            if d == 2 and (abs(q[1]) > 1e-9 or abs(q[2]) > 1e-9):
                raise ctx.fail(where, "2D local frames rotate about z only: x and y must be 0")
            if model == "quadrotor" and (abs(q[1]) > 1e-9 or abs(q[2]) > 1e-9):
                raise ctx.fail(
                    where,
                    "the quadrotor model's local frames are the vehicles' headings: rotations about z only "
                    "(x and y must be 0)",
                )
            frames[k] = q
        missing = [ids[k] for k in formation.followers if k not in given]
        if missing:
            raise ctx.fail("simulation.local_frames", f"no frame for follower(s) {', '.join(missing)}")
    else:
        raise ctx.fail(
            "simulation.local_frames", f"expected identity, random, random_yaw or a mapping, got {spec!r}"
        )
    return SimulationConfig(
        model=model,
        duration=duration,
        dt=dt,
        initial=initial,
        disturbance=disturbance,
        local_frames=frames,
        local_frames_spec=spec,
        seed=seed,
        sample_dt=sample_dt,
        quadrotor=quad,
    )


@functools.lru_cache(maxsize=32)
def sitl_params(kind: str, name: str) -> Any:
    """The SITL's Airframe (kind 'airframe') or PidGains ('gains') of a name or path, loaded once per process."""
    from sitl.config import Airframe, PidGains

    return (Airframe if kind == "airframe" else PidGains).load(name)


QUADROTOR_KEYS = {
    "control_rate", "floor", "settle_time", "airframe", "gains", "velocity_integral", "leader_kp", "altitude_kp",
    "position_noise", "seed", "wind",
}
WIND_KEYS = {"mean", "sigma", "length_scales", "airspeed_floor", "fixed_airspeed", "per_vehicle", "gusts"}
GUST_KEYS = {"t0", "duration", "amplitude", "shape", "agents"}


def _parse_quadrotor(
    ctx: Ctx, obj: Any, ids: list[str], index: dict[str, int], physics_rate: float | None
) -> QuadrotorConfig:
    """`simulation.quadrotor` (validated whatever the model; ``physics_rate`` None: not the quadrotor model)."""
    w = "simulation.quadrotor"
    q = check_keys(ctx, w, obj if obj is not None else {}, set(), QUADROTOR_KEYS)
    dflt = QuadrotorConfig()

    def flag(where: str, v: Any) -> bool:
        if not isinstance(v, bool):
            raise ctx.fail(where, f"expected true or false, got {v!r}")
        return v

    rate = positive(ctx, f"{w}.control_rate", q.get("control_rate", dflt.control_rate))
    if physics_rate is not None and rate > physics_rate + 1e-9:
        raise ctx.fail(f"{w}.control_rate", f"{rate:g} Hz is faster than the physics ({physics_rate:g} Hz, 1/dt)")
    floor = as_float(ctx, f"{w}.floor", q.get("floor", dflt.floor))
    settle = as_float(ctx, f"{w}.settle_time", q.get("settle_time", dflt.settle_time))
    if settle < 0:
        raise ctx.fail(f"{w}.settle_time", f"must be >= 0, got {q['settle_time']!r}")
    files = {}
    for key in ("airframe", "gains"):
        v = q.get(key, getattr(dflt, key))
        if not isinstance(v, str) or not v.strip():
            raise ctx.fail(f"{w}.{key}", f"expected a name in sitl/airframes/ or a YAML path, got {v!r}")
        try:
            sitl_params(key, v)
        except FileNotFoundError as exc:
            raise ctx.fail(f"{w}.{key}", str(exc)) from None
        except (KeyError, TypeError, ValueError) as exc:
            raise ctx.fail(f"{w}.{key}", f"{v}: not a valid {key} file ({type(exc).__name__}: {exc})") from None
        files[key] = v
    vi = q.get("velocity_integral", True)
    if isinstance(vi, dict):
        vi = check_keys(ctx, f"{w}.velocity_integral", vi, set(), {"xy", "z"})
        vi_xy = flag(f"{w}.velocity_integral.xy", vi.get("xy", True))
        vi_z = flag(f"{w}.velocity_integral.z", vi.get("z", True))
    elif isinstance(vi, bool):
        vi_xy = vi_z = vi
    else:
        raise ctx.fail(f"{w}.velocity_integral", f"expected true, false or {{xy: bool, z: bool}}, got {vi!r}")
    leader_kp = positive(ctx, f"{w}.leader_kp", q.get("leader_kp", dflt.leader_kp))
    altitude_kp = positive(ctx, f"{w}.altitude_kp", q.get("altitude_kp", dflt.altitude_kp))
    noise = as_float(ctx, f"{w}.position_noise", q.get("position_noise", 0.0))
    if noise < 0:
        raise ctx.fail(f"{w}.position_noise", f"must be >= 0, got {q['position_noise']!r}")
    seed = q.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ctx.fail(f"{w}.seed", f"expected a non-negative integer, got {seed!r}")
    wind = None
    if q.get("wind") is not None:
        wind = _parse_wind(ctx, f"{w}.wind", q["wind"], ids, index, seed)
    return QuadrotorConfig(
        control_rate=rate, floor=floor, settle_time=settle, airframe=files["airframe"], gains=files["gains"],
        velocity_integral_xy=vi_xy, velocity_integral_z=vi_z, leader_kp=leader_kp, altitude_kp=altitude_kp,
        position_noise=noise, seed=seed, wind=wind,
    )


def _parse_wind(ctx: Ctx, w: str, obj: Any, ids: list[str], index: dict[str, int], seed: int) -> Any:
    """`simulation.quadrotor.wind` -> sitl.config.WindConfig (world frame; gust t0 in scenario time)."""
    from sitl.config import GustConfig, WindConfig

    d = check_keys(ctx, w, obj, set(), WIND_KEYS)
    dflt = WindConfig()
    mean = as_vector(ctx, f"{w}.mean", d.get("mean", [0.0, 0.0, 0.0]))
    sigma = as_vector(ctx, f"{w}.sigma", d.get("sigma", [0.0, 0.0, 0.0]))
    if np.any(sigma < 0):
        raise ctx.fail(f"{w}.sigma", f"standard deviations must be >= 0, got {d['sigma']!r}")
    lengths = as_vector(ctx, f"{w}.length_scales", d.get("length_scales", list(dflt.length_scales)))
    if np.any(lengths <= 0):
        raise ctx.fail(f"{w}.length_scales", f"Dryden length scales must be > 0 (m), got {d['length_scales']!r}")
    floor = positive(ctx, f"{w}.airspeed_floor", d.get("airspeed_floor", dflt.airspeed_floor))
    fixed = d.get("fixed_airspeed")
    if fixed is not None:
        fixed = positive(ctx, f"{w}.fixed_airspeed", fixed)
    per_vehicle = d.get("per_vehicle", True)
    if not isinstance(per_vehicle, bool):
        raise ctx.fail(f"{w}.per_vehicle", f"expected true or false, got {per_vehicle!r}")
    gusts_raw = d.get("gusts", []) or []
    if not isinstance(gusts_raw, list):
        raise ctx.fail(f"{w}.gusts", "expected a list of {t0, duration, amplitude, shape, agents} gusts")
    gusts = []
    for k, g in enumerate(gusts_raw):
        where = f"{w}.gusts[{k}]"
        g = check_keys(ctx, where, g, {"t0", "duration", "amplitude"}, {"shape", "agents"})
        t0 = as_float(ctx, f"{where}.t0", g["t0"])
        dur = positive(ctx, f"{where}.duration", g["duration"])
        amp = as_vector(ctx, f"{where}.amplitude", g["amplitude"])
        shape = g.get("shape", "pulse")
        if shape not in ("pulse", "ramp"):
            raise ctx.fail(f"{where}.shape", f"must be pulse or ramp, got {shape!r}")
        vehicles = None
        if g.get("agents") is not None:
            if not isinstance(g["agents"], list) or not g["agents"]:
                raise ctx.fail(f"{where}.agents", "expected a non-empty list of agent ids")
            vehicles = []
            for j, a in enumerate(g["agents"]):
                a = agent_id(ctx, f"{where}.agents[{j}]", a)
                if a not in index:
                    raise ctx.fail(f"{where}.agents[{j}]", f"unknown agent {a} (agents: {', '.join(ids)})")
                vehicles.append(index[a])
            vehicles = tuple(vehicles)
        gusts.append(GustConfig(t0=t0, duration=dur, amplitude=tuple(amp), shape=shape, vehicles=vehicles))
    return WindConfig(
        mean=tuple(mean), sigma=tuple(sigma), length_scales=tuple(lengths), airspeed_floor=floor,
        fixed_airspeed=fixed, per_vehicle=per_vehicle, gusts=tuple(gusts), seed=seed,
    )


# --- the mocap section (issue: motion capture) ----------------------------------------------

# optitrack/vicon/qualisys/vrpn/mock: libmotioncapture in a child process (swarm.mocap.live); natnet: the
# ground station's own in-process NatNet decoder (swarm.mocap.natnet_client), the low-latency OptiTrack path
LIVE_MOCAP_TYPES = ("optitrack", "natnet", "vicon", "qualisys", "vrpn", "mock")
FILE_MOCAP_TYPES = ("motive_csv", "recording")
MOCAP_COMMON_KEYS = {"type", "bodies", "up_axis", "units", "euler_order", "max_speed"}


@dataclass(frozen=True)
class MocapConfig:
    """`mocap:`: where poses come from and how to read them (see docs/mocap.md)."""

    type: str | None  # None: `swarm replay` infers it from its SOURCE
    bodies: dict[str, str]  # agent id -> rigid body name
    up_axis: str | None = None  # 'z' | 'y'; None: the source's default
    units: str | None = None  # 'm' | 'mm'; None: the file header decides
    euler_order: str | None = None
    max_speed: float = 8.0  # m/s: faster implied motion is a marker swap or ghost
    options: dict[str, Any] = field(default_factory=dict)  # live client keys (hostname, ...)


def parse_mocap(obj: Any, ctx: Ctx, top: dict[str, Any]) -> MocapConfig:
    if not isinstance(obj, dict):
        raise ctx.fail("mocap", "expected a mapping")
    m = {str(k): v for k, v in obj.items()}
    kind = m.get("type")
    if kind is not None and kind not in LIVE_MOCAP_TYPES + FILE_MOCAP_TYPES:
        raise ctx.fail("mocap.type", f"unknown type {kind!r} (known: {', '.join(LIVE_MOCAP_TYPES + FILE_MOCAP_TYPES)})")
    extra = set(m) - MOCAP_COMMON_KEYS
    if extra and kind not in LIVE_MOCAP_TYPES:
        raise ctx.fail("mocap", f"unknown key(s) {', '.join(sorted(extra))} (allowed: {', '.join(sorted(MOCAP_COMMON_KEYS))})")
    if extra and kind in LIVE_MOCAP_TYPES:  # the client's own keys, checked here so `swarm check` sees a typo
        known = _live_client_keys(kind)
        for key in sorted(extra - known):
            raise ctx.fail(f"mocap.{key}", f"unknown key for type {kind} (known: {', '.join(sorted(known))})")
    ids = [str(a) for a in (top.get("formation", {}) or {}).get("agents", [])]
    bodies_raw = m.get("bodies")
    if bodies_raw is None and isinstance(top.get("vehicles"), dict):  # default: the vehicles' rigid_body names
        bodies_raw = {k: v.get("rigid_body") for k, v in top["vehicles"].items() if isinstance(v, dict)}
    if not isinstance(bodies_raw, dict) or not bodies_raw:
        raise ctx.fail("mocap.bodies", "expected a mapping {agent id: rigid body name}")
    bodies: dict[str, str] = {}
    for key, name in bodies_raw.items():
        a = agent_id(ctx, f"mocap.bodies.{key}", key)
        if a not in ids:
            raise ctx.fail(f"mocap.bodies.{key}", f"unknown agent {a} (agents: {', '.join(ids)})")
        if not isinstance(name, (str, int)) or not str(name).strip():
            raise ctx.fail(f"mocap.bodies.{key}", f"expected a rigid body name, got {name!r}")
        bodies[a] = str(name)
    if len(set(bodies.values())) != len(bodies):
        raise ctx.fail("mocap.bodies", "two agents share one rigid body")
    missing = [a for a in ids if a not in bodies]
    if missing:
        raise ctx.fail("mocap.bodies", f"no rigid body for agent(s) {', '.join(missing)}")
    up = m.get("up_axis")
    if up is not None and up not in ("y", "z"):
        raise ctx.fail("mocap.up_axis", f"must be y or z, got {up!r}")
    units = m.get("units")
    if units is not None and units not in ("m", "mm"):
        raise ctx.fail("mocap.units", f"must be m or mm, got {units!r}")
    order = m.get("euler_order")
    if order is not None and (not isinstance(order, str) or sorted(order.upper()) != ["X", "Y", "Z"]):
        raise ctx.fail("mocap.euler_order", f"expected an order like XYZ, got {order!r}")
    max_speed = positive(ctx, "mocap.max_speed", m.get("max_speed", 8.0))
    return MocapConfig(
        type=kind, bodies=bodies, up_axis=up, units=units, euler_order=order.upper() if order else None,
        max_speed=max_speed, options={k: m[k] for k in extra},
    )


def _live_client_keys(kind: str) -> set[str]:
    """The keys a live source of this type takes besides MOCAP_COMMON_KEYS."""
    if kind == "natnet":
        from swarm.mocap.natnet_client import CONFIG_KEYS

        return set(CONFIG_KEYS) - MOCAP_COMMON_KEYS
    from swarm.mocap.live import CLIENT_KEYS, OWN_KEYS

    return (set(CLIENT_KEYS[kind]) | OWN_KEYS) - MOCAP_COMMON_KEYS


register_section("mocap", parse_mocap)

# The deployment sections (vehicles, sitl, signing) live in swarm.config.deployment and register themselves.
from swarm.config import deployment as _deployment  # noqa: E402,F401
