"""Rigidity matrix (eq. 12), Lemma 1 ranks, Lemma 3, realisation from distances."""

import numpy as np
import pytest

from swarm.core.formation import (
    Formation,
    complete_edges,
    f_of_positions,
    realize_distances,
    required_rank,
    rigidity_matrix,
    rigidity_report,
)


def _formation(shape, edges, leaders=(0, 1), rho=0.1):
    shape = np.asarray(shape, float)
    n, d = shape.shape
    edges = np.asarray(edges, dtype=np.int64)
    return Formation(
        ids=tuple(str(k + 1) for k in range(n)),
        leaders=np.array(leaders),
        followers=np.array([k for k in range(n) if k not in leaders]),
        dimension=d,
        rho=rho,
        edges=edges,
        desired_distances=np.linalg.norm(shape[edges[:, 1]] - shape[edges[:, 0]], axis=1),
        desired_shape=shape,
    )


@pytest.mark.parametrize("d", [2, 3])
def test_rigidity_matrix_is_the_jacobian_of_f(d):
    rng = np.random.default_rng(4)
    n, rho = 6, 0.2
    p = rng.normal(size=(n, d))
    edges = complete_edges(n)
    r = rigidity_matrix(p, edges, rho)
    fd = np.empty_like(r)
    h = 1e-6
    for c in range(n * d):
        dp = np.zeros(n * d)
        dp[c] = h
        fd[:, c] = (f_of_positions(p + dp.reshape(n, d), edges, rho) - f_of_positions(p - dp.reshape(n, d), edges, rho)) / (2 * h)
    assert np.allclose(r, fd, atol=1e-7)


TRI = [[0, 0], [1, 0], [0.5, 0.8]]
SQUARE = [[0, 0], [1, 0], [1, 1], [0, 1]]
K4 = [[-0.5, 0, 0], [0.5, 0, 0], [0, 0.866, 0], [0, 0.289, 0.816]]
PYRAMID = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0.8]]


@pytest.mark.parametrize(
    "shape, edges, rigid",
    [
        (TRI, [[0, 1], [1, 2], [0, 2]], True),  # 2D triangle
        (SQUARE, [[0, 1], [1, 2], [2, 3], [3, 0]], False),  # 2D square without a diagonal
        (SQUARE, [[0, 1], [1, 2], [2, 3], [3, 0], [0, 2]], True),  # with one diagonal
        (K4, complete_edges(4), True),  # 3D K4
        # square pyramid: base square + 4 slant edges = 8 < 3*5-6 = 9 edges
        (PYRAMID, [[0, 1], [1, 2], [2, 3], [3, 0], [0, 4], [1, 4], [2, 4], [3, 4]], False),
        (PYRAMID, [[0, 1], [1, 2], [2, 3], [3, 0], [0, 4], [1, 4], [2, 4], [3, 4], [0, 2]], True),
    ],
)
def test_lemma1_rank_for_known_graphs(shape, edges, rigid):
    f = _formation(shape, edges)
    rep = rigidity_report(f)
    d = f.dimension
    assert rep.rank_required == d * f.n - d * (d + 1) // 2
    assert rep.rigid is rigid
    if not rigid:
        assert rep.rank < rep.rank_required


def test_required_rank_closed_form():
    assert required_rank(3, 2) == 3
    assert required_rank(4, 3) == 6
    assert required_rank(6, 2) == 9


def test_lemma3_bound_on_vectors_with_zero_leader_edges():
    """x^T R_E M R_E^T x >= lambda_min^+ ||x||^2 for x zero on leader-leader edges (Lemma 3)."""
    f = _formation(K4, complete_edges(4))
    rep = rigidity_report(f)
    assert rep.redundant_edges == 0
    r = rigidity_matrix(f.desired_shape, f.edges, f.rho)
    mbar = np.kron(np.diag([0, 0, 1, 1.0]), np.eye(3))
    g = r @ mbar @ r.T
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.normal(size=f.m)
        x[0] = 0.0  # edge 1-2 joins the two leaders
        assert x @ g @ x >= rep.lambda_min_plus * (x @ x) * (1 - 1e-9)


def test_redundant_edges_are_reported():
    # 2D, 2 leaders, complete graph on 4 agents: 5 follower edges but only 2*2 = 4 follower dofs
    f = _formation(SQUARE, complete_edges(4))
    assert rigidity_report(f).redundant_edges == 1


@pytest.mark.parametrize("d", [2, 3])
def test_realize_distances_recovers_a_shape(d):
    rng = np.random.default_rng(d)
    p = rng.normal(size=(6, d))
    edges = complete_edges(6)
    dist = np.linalg.norm(p[edges[:, 1]] - p[edges[:, 0]], axis=1)
    q, res = realize_distances(6, d, edges, dist)
    assert res < 1e-8
    assert np.allclose(np.linalg.norm(q[edges[:, 1]] - q[edges[:, 0]], axis=1), dist, atol=1e-8)


def test_realize_distances_reports_impossible_distances():
    # triangle inequality violated: 1 + 1 < 3
    edges = np.array([[0, 1], [1, 2], [0, 2]])
    _, res = realize_distances(3, 2, edges, np.array([1.0, 1.0, 3.0]))
    assert res > 0.1


def test_lambda_min_plus_scales_as_one_over_rho_squared():
    """R_E = diag(g_k^T) H_bar / rho (eq. 12), so every eigenvalue of R_E M_bar R_E^T goes as 1/rho^2."""
    import dataclasses

    f = _formation(K4, complete_edges(4), rho=0.1)
    lam = rigidity_report(f).lambda_min_plus
    for rho in (0.05, 0.2, 0.37):
        assert np.isclose(rigidity_report(dataclasses.replace(f, rho=rho)).lambda_min_plus, lam * (0.1 / rho) ** 2)


def test_directed_follower_edges_match_the_definition():
    """Vectorised directed edges == the plain double loop (each follower, each incident edge in config order),
    and the observers matrix marks exactly those (follower, neighbour) pairs."""
    rng = np.random.default_rng(11)
    for n, leaders in ((5, (0, 1)), (12, (3, 7, 0)), (30, (29, 2))):
        shape = rng.normal(size=(n, 2))
        edges = complete_edges(n)[rng.random(n * (n - 1) // 2) < 0.4]
        f = _formation(shape, edges, leaders=leaders)
        want = []
        for i in f.followers:
            for k, (a, b) in enumerate(edges.tolist()):
                if a == i:
                    want.append((a, b, k))
                elif b == i:
                    want.append((b, a, k))
        obs, nbr, eid = f.directed_follower_edges()
        assert list(zip(obs.tolist(), nbr.tolist(), eid.tolist())) == want
        sees = f.observers_matrix()
        assert {(int(i), int(j)) for i, j in zip(*np.nonzero(sees))} == {(a, b) for a, b, _ in want}
