"""The scenario's `simulation` section, with its `quadrotor` settings and wind (docs/config.md, docs/sweeps.md)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.config.formation import LEADER_TOL_ABS, LEADER_TOL_REL, no_coincident
from swarm.config.schema import Ctx, agent_id, as_float, as_vector, check_keys, positive
from swarm.core.formation import Formation
from swarm.core.rotations import quat_normalize, random_quats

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
    leader_kp: float = 2.0  # 1/s, the gain g of the leaders' PI tracker (the daemon's flight.leader_gain role)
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
    no_coincident(ctx, "simulation.initial", initial[:, :d], ids)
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
    from sitl.yaml_spec import SpecError, parse_wind

    try:  # the SITL's one wind parser; a scenario's gusts name their `agents`
        return parse_wind(obj, w, ids, gust_key="agents", seed=seed)
    except SpecError as exc:
        raise ctx.fail(exc.where, exc.what) from None

