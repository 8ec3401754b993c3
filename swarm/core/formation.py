"""The formation model: graph, desired elevation-angle functions and elevation-angle rigidity.

Pure math, no I/O. Positions are world-frame arrays shaped (n, d) with d = 2 or 3 (a 2D
formation lives in the world's horizontal plane). Edge k joins agents ``edges[k] = (i, j)``;
its incidence row has +1 at the head j and -1 at the tail i, so ``H p`` stacks ``p_j - p_i``.

Paper references (Cheah & Deghat): f_ij = l_ij / rho (eqs. 6 and 9), the rigidity matrix
R_E = diag(rho^-1 g_k^T) (H kron I_d) (eq. 12), Lemma 1 (rank test) and Lemma 3 (lambda_min^+).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Formation:
    """A leader-follower formation: who senses whom and the desired shape.

    ``ids`` are the agents' names as strings, in config order; ``leaders`` and ``followers``
    are index arrays into them. ``desired_distances`` has one entry per edge (l*_k) and
    ``desired_shape`` (n, d) is a configuration realising them (given, or found by
    :func:`realize_distances`).
    """

    ids: tuple[str, ...]
    leaders: np.ndarray  # (n_l,) int
    followers: np.ndarray  # (n_f,) int
    dimension: int  # 2: virtual rods of height rho; 3: virtual balls of radius rho
    rho: float  # h_c (2D) or r_c (3D), metres
    edges: np.ndarray  # (m, 2) int, undirected, config order
    desired_distances: np.ndarray  # (m,) metres
    desired_shape: np.ndarray  # (n, d) metres

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def m(self) -> int:
        return len(self.edges)

    @property
    def f_star(self) -> np.ndarray:
        """Desired elevation-angle functions f*_k = l*_k / rho (eqs. 6, 9)."""
        return self.desired_distances / self.rho

    def leader_mask(self) -> np.ndarray:
        mask = np.zeros(self.n, dtype=bool)
        mask[self.leaders] = True
        return mask

    def edge_label(self, k: int) -> str:
        i, j = self.edges[k]
        return f"{self.ids[i]}_{self.ids[j]}"

    def directed_follower_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each follower i and each neighbour j: (observer i, neighbour j, edge index k).

        Sorted by follower (in ``followers`` order) so that per-follower sums are contiguous.
        Every follower of a rigid formation has at least one neighbour.
        """
        edges = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2)
        row = np.full(self.n, -1, dtype=np.int64)  # each agent's place in ``followers`` (-1: a leader)
        row[np.asarray(self.followers, dtype=np.int64)] = np.arange(len(self.followers))
        k = np.arange(len(edges), dtype=np.int64)
        obs = np.concatenate([edges[:, 0], edges[:, 1]])
        nbr = np.concatenate([edges[:, 1], edges[:, 0]])
        eid = np.concatenate([k, k])
        keep = row[obs] >= 0
        obs, nbr, eid = obs[keep], nbr[keep], eid[keep]
        order = np.lexsort((eid, row[obs]))  # by follower, then by edge index (config order)
        return obs[order], nbr[order], eid[order]

    def observers_matrix(self) -> np.ndarray:
        """(n, n) bool: ``[i, j]`` is True when follower i senses agent j (the directed follower edges)."""
        obs, nbr, _ = self.directed_follower_edges()
        sees = np.zeros((self.n, self.n), dtype=bool)
        sees[obs, nbr] = True
        return sees


def complete_edges(n: int) -> np.ndarray:
    """All pairs (i, j), i < j, in agent order."""
    return np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=np.int64).reshape(-1, 2)


def edge_lengths(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p[edges[:, 1]] - p[edges[:, 0]], axis=1)


def f_of_positions(p: np.ndarray, edges: np.ndarray, rho: float) -> np.ndarray:
    """f_E(p) = l / rho per edge (eqs. 6, 9), from world positions (for analysis and logging)."""
    return edge_lengths(p, edges) / rho


def incidence_matrix(n: int, edges: np.ndarray) -> np.ndarray:
    """H (m, n): +1 at the head j, -1 at the tail i of edge (i, j)."""
    h = np.zeros((len(edges), n))
    rows = np.arange(len(edges))
    h[rows, edges[:, 0]] = -1.0
    h[rows, edges[:, 1]] = 1.0
    return h


def rigidity_matrix(p: np.ndarray, edges: np.ndarray, rho: float) -> np.ndarray:
    """Elevation-angle rigidity matrix R_E = diag(rho^-1 g_k^T) (H kron I_d) (eq. 12), (m, d n).

    Row k holds -g_k^T / rho in agent i's columns and +g_k^T / rho in agent j's, with g_k the
    unit bearing from i to j: the Jacobian of f_k = ||p_j - p_i|| / rho.
    """
    n, d = p.shape
    e = p[edges[:, 1]] - p[edges[:, 0]]
    g = e / np.linalg.norm(e, axis=1, keepdims=True)
    r = np.zeros((len(edges), n * d))
    for k, (i, j) in enumerate(edges):
        r[k, d * i : d * i + d] = -g[k] / rho
        r[k, d * j : d * j + d] = g[k] / rho
    return r


def required_rank(n: int, d: int) -> int:
    """Rank of R_E for infinitesimal elevation-angle rigidity (Lemma 1): d n - d(d+1)/2."""
    return d * n - d * (d + 1) // 2


@dataclass(frozen=True)
class RigidityReport:
    n: int
    m: int
    d: int
    rank: int
    rank_required: int
    lambda_min_plus: float  # smallest positive eigenvalue of R_E M_bar R_E^T (Lemma 3)
    follower_edges: int  # edges with at least one follower
    follower_rank: int  # rank of R_E M_bar (the follower columns)
    theta_min_deg: float  # smallest desired elevation angle
    theta_max_deg: float  # largest desired elevation angle

    @property
    def rigid(self) -> bool:
        return self.rank == self.rank_required

    @property
    def redundant_edges(self) -> int:
        """Follower edges beyond the rank of the follower columns.

        When positive, R_E M_bar R_E^T has null directions other than the leader-leader edges, so
        Lemma 3's bound x^T R_E M_bar R_E^T x >= lambda_min^+ ||x||^2 need not hold for every error
        vector: eq. (24) then holds only near the desired formation, not globally.
        """
        return self.follower_edges - self.follower_rank


def elevation_angles(distances: np.ndarray, rho: float, dimension: int) -> np.ndarray:
    """theta = arctan(h_c / l) in 2D (eq. 5), theta = 2 arcsin(r_c / l) in 3D (eq. 8); radians."""
    if dimension == 2:
        return np.arctan2(rho, distances)
    return 2.0 * np.arcsin(np.clip(rho / distances, -1.0, 1.0))


def rigidity_report(formation: Formation, p: np.ndarray | None = None) -> RigidityReport:
    """Lemma 1's rank test and Lemma 3's lambda_min^+ at ``p`` (default: the desired shape)."""
    f = formation
    p = f.desired_shape if p is None else p
    d = f.dimension
    r_e = rigidity_matrix(p, f.edges, f.rho)
    sv = np.linalg.svd(r_e, compute_uv=False)
    tol = max(r_e.shape) * np.finfo(float).eps * (sv[0] if sv.size else 0.0) * 1e3
    rank = int(np.sum(sv > tol))
    m_bar = np.kron(np.diag((~f.leader_mask()).astype(float)), np.eye(d))
    gram = r_e @ m_bar @ r_e.T
    eig = np.linalg.eigvalsh(gram)
    scale = max(1.0, float(eig.max(initial=0.0)))
    positive = eig[eig > 1e-9 * scale]
    lam = float(positive.min()) if positive.size else 0.0
    r_f = r_e @ m_bar
    fsv = np.linalg.svd(r_f, compute_uv=False)
    follower_rank = int(np.sum(fsv > tol))
    leader = f.leader_mask()
    follower_edges = int(np.sum(~(leader[f.edges[:, 0]] & leader[f.edges[:, 1]])))
    theta = np.degrees(elevation_angles(f.desired_distances, f.rho, d))
    return RigidityReport(
        n=f.n,
        m=f.m,
        d=d,
        rank=rank,
        rank_required=required_rank(f.n, d),
        lambda_min_plus=lam,
        follower_edges=follower_edges,
        follower_rank=follower_rank,
        theta_min_deg=float(theta.min()),
        theta_max_deg=float(theta.max()),
    )


def realize_distances(
    n: int,
    d: int,
    edges: np.ndarray,
    distances: np.ndarray,
    starts: int = 12,
    seed: int = 0,
    iterations: int = 400,
) -> tuple[np.ndarray, float]:
    """A configuration in R^d whose edge lengths best match ``distances`` (least squares).

    Levenberg-Marquardt on r_k(p) = ||p_j - p_i|| - l*_k from several random starts; returns the
    best configuration (centred) and its residual max_k |r_k| in metres.
    """
    rng = np.random.default_rng(seed)
    scale = float(np.mean(distances)) if len(distances) else 1.0
    best_p, best_res = None, np.inf
    for _ in range(starts):
        p = rng.normal(scale=scale, size=(n, d))
        lam = 1e-3
        cost = _stress(p, edges, distances)
        for _ in range(iterations):
            e = p[edges[:, 1]] - p[edges[:, 0]]
            length = np.linalg.norm(e, axis=1)
            length = np.where(length < 1e-12, 1e-12, length)
            res = length - distances
            jac = rigidity_matrix(p, edges, 1.0) if np.all(length > 1e-12) else _safe_jacobian(p, edges)
            jtj = jac.T @ jac
            grad = jac.T @ res
            while True:
                step = np.linalg.solve(jtj + lam * (np.diag(np.diag(jtj)) + 1e-9 * np.eye(n * d)), -grad)
                cand = p + step.reshape(n, d)
                c_new = _stress(cand, edges, distances)
                if c_new < cost:
                    p, cost, lam = cand, c_new, max(lam / 3.0, 1e-12)
                    break
                lam *= 4.0
                if lam > 1e12:
                    break
            if lam > 1e12 or cost < 1e-26:
                break
        res_max = float(np.max(np.abs(edge_lengths(p, edges) - distances))) if len(edges) else 0.0
        if res_max < best_res:
            best_p, best_res = p - p.mean(axis=0), res_max
        if best_res < 1e-10:
            break
    return best_p, best_res


def _stress(p: np.ndarray, edges: np.ndarray, distances: np.ndarray) -> float:
    return float(np.sum((edge_lengths(p, edges) - distances) ** 2))


def _safe_jacobian(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    jitter = 1e-9 * np.random.default_rng(1).normal(size=p.shape)
    return rigidity_matrix(p + jitter, edges, 1.0)
