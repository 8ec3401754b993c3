"""The scenario's law sections: `formation`, `control` and `leaders_motion` (docs/config.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm.config.schema import Ctx, agent_id, as_float, as_vector, check_keys, positive
from swarm.core.formation import Formation, complete_edges, edge_lengths, realize_distances, rigidity_report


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
        no_coincident(ctx, "formation.desired.shape", shape, ids)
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


def no_coincident(ctx: Ctx, where: str, p: np.ndarray, ids: list[str]) -> None:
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

