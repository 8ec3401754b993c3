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
        fd[:, c] = (f_of_positions(p + dp.reshape(n, d), edges, rho)
                    - f_of_positions(p - dp.reshape(n, d), edges, rho)) / (2 * h)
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
    assert lam > 0
    for rho in (0.05, 0.2, 0.37):
        got = rigidity_report(dataclasses.replace(f, rho=rho)).lambda_min_plus
        np.testing.assert_allclose(got, lam * (0.1 / rho) ** 2, rtol=1e-9, atol=0)  # relative only: 0 fails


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


def _lambda_independent(p, edges, leaders, rho):
    """lambda_min^+ without swarm.core.formation: the Jacobian of f_k = ||p_j - p_i|| / rho by central
    differences, restricted to the follower columns (R_E M_bar), and its smallest positive singular
    value squared (the non-zero eigenvalues of R_E M_bar R_E^T are those of (R_E M_bar)^T R_E M_bar)."""
    p = np.asarray(p, float)
    n, d = p.shape
    edges = np.asarray(edges)

    def f(q):
        return np.linalg.norm(q[edges[:, 1]] - q[edges[:, 0]], axis=1) / rho

    cols = []
    for a in range(n):
        if a in leaders:
            continue
        for c in range(d):
            dq = np.zeros_like(p)
            dq[a, c] = 1e-6
            cols.append((f(p + dq) - f(p - dq)) / 2e-6)
    sv = np.linalg.svd(np.array(cols).T, compute_uv=False)
    return float(np.min(sv[sv > 1e-6 * sv.max()]) ** 2)


REGULAR_K4 = [[-0.5, 0, 0], [0.5, 0, 0], [0, np.sqrt(3) / 2, 0], [0, np.sqrt(3) / 6, np.sqrt(2 / 3)]]


@pytest.mark.parametrize("rho", [0.1, 0.15, 0.37])
def test_lambda_min_plus_of_the_triangle_by_hand(rho):
    """2D triangle, leaders 0 and 1, follower 2: only edges (0,2) and (1,2) have follower columns, so
    R_E M_bar R_E^T = rho^-2 [[0, 0, 0], [0, 1, c], [0, c, 1]] with c = g_02 . g_12 (the cosine of the
    angle at the follower); eigenvalues 0, (1 - c) / rho^2, (1 + c) / rho^2 -> lambda_min^+ = (1 - c) / rho^2.
    TRI: c = (-0.25 + 0.64) / 0.89, so (1 - c) = 0.5 / 0.89; the equilateral triangle: c = 1/2."""
    for shape, one_minus_c in ((TRI, 0.5 / 0.89), ([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2]], 0.5)):
        f = _formation(shape, complete_edges(3), rho=rho)
        lam = rigidity_report(f).lambda_min_plus
        assert lam > 0
        np.testing.assert_allclose(lam, one_minus_c / rho**2, rtol=1e-9, atol=0)
        np.testing.assert_allclose(lam, _lambda_independent(shape, f.edges, (0, 1), rho), rtol=1e-6, atol=0)


def test_lambda_min_plus_of_k4_by_hand():
    """Regular tetrahedron, unit edges, leaders 0 and 1: both followers moving along the leader edge's
    direction t (g_23 . t = 0, g_02 . t = -g_12 . t = 1/2) is an eigenvector of (R_E M_bar)^T R_E M_bar with
    eigenvalue 1/2 (twice: in phase and in antiphase); the others are 3/2, (7 +- sqrt 17) / 4 and 0
    (trace 6 = 4 single-follower edges + 2 for edge (2,3)), so lambda_min^+ = 1 / (2 rho^2). The square
    with both diagonals (2D K4, leaders 0 and 1): the reflection x -> 1 - x splits it into
    [[5/2, 1/2], [1/2, 3/2]] and [[1/2, 1/2], [1/2, 3/2]], lambda_min^+ = (1 - 1/sqrt 2) / rho^2."""
    for shape, want in ((REGULAR_K4, 0.5), (SQUARE, 1 - 1 / np.sqrt(2))):
        for rho in (0.1, 0.25):
            f = _formation(shape, complete_edges(4), rho=rho)
            lam = rigidity_report(f).lambda_min_plus
            assert lam > 0
            np.testing.assert_allclose(lam, want / rho**2, rtol=1e-9, atol=0)
            np.testing.assert_allclose(lam, _lambda_independent(shape, f.edges, (0, 1), rho), rtol=1e-6, atol=0)


@pytest.mark.parametrize("d", [2, 3])
def test_lambda_min_plus_equals_an_independent_eigen_computation(d):
    rng = np.random.default_rng(40 + d)
    for n, nl in ((5, 2), (7, 3), (6, 1 if d == 2 else 2)):
        p = rng.normal(size=(n, d))
        f = _formation(p, complete_edges(n), leaders=tuple(range(nl)))
        lam = rigidity_report(f).lambda_min_plus
        assert lam > 0
        np.testing.assert_allclose(lam, _lambda_independent(p, f.edges, tuple(range(nl)), f.rho), rtol=1e-6, atol=0)


def test_swarm_check_prints_the_triangle_s_lambda_min_plus(capsys):
    """The paper's experiment triangle (equilateral, h_c = 0.15 m): lambda_min^+ = 0.5 / 0.15^2 = 22.2222."""
    from pathlib import Path

    from swarm.cli import main

    path = Path(__file__).resolve().parents[1] / "configs" / "paper" / "experiment_triangle_2d.yaml"
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"lambda_min^+(R_E M_bar R_E^T) = {0.5 / 0.15**2:.6g}\n" in out


def test_elevation_angles_closed_forms():
    """Eq. (5): theta = arctan(h_c / l), 45 deg at l = h_c; eq. (8): theta = 2 arcsin(r_c / l), 60 deg at
    l = 2 r_c (the paper's upper end, pi / 3) and 2 arcsin(1/4) at l = 4 r_c."""
    from swarm.core.formation import elevation_angles

    np.testing.assert_allclose(elevation_angles(np.array([0.15, 0.3]), 0.15, 2), [np.pi / 4, np.arctan(0.5)],
                               rtol=1e-12)
    np.testing.assert_allclose(elevation_angles(np.array([0.2, 0.4]), 0.1, 3), [np.pi / 3, 2 * np.arcsin(0.25)],
                               rtol=1e-12)
    rep = rigidity_report(_formation(REGULAR_K4, complete_edges(4), rho=0.5))  # unit edges, l = 2 r_c
    np.testing.assert_allclose([rep.theta_min_deg, rep.theta_max_deg], [60.0, 60.0], rtol=1e-9)
