"""The `mocap` section: where poses come from and how to read them (docs/mocap.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from swarm.config.schema import Ctx, agent_id, positive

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
        raise ctx.fail("mocap", f"unknown key(s) {', '.join(sorted(extra))} "
                                f"(allowed: {', '.join(sorted(MOCAP_COMMON_KEYS))})")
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
