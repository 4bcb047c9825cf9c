"""Spectral facts of Sec. IV against closed forms and the paper's printed numbers."""

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import relest_opt as ro


@pytest.mark.parametrize("n", [3, 5, 10, 36, 101])
def test_complete_graph_eta_star_is_one_over_n_and_rate_zero(n):
    s = ro.spectral_summary(ro.graphs.complete(n))
    assert s.lambda_1 == pytest.approx(n / (n - 1), abs=1e-12)
    assert s.lambda_max == pytest.approx(n / (n - 1), abs=1e-12)
    assert s.eta_star == pytest.approx(1 / n, abs=1e-12)
    assert s.rate_eta_star == pytest.approx(0.0, abs=1e-12)
    assert s.rate_lower_bound is None  # eq. (25) needs a non-complete graph


def test_table1_closed_forms_match_the_numerical_spectrum():
    worst = 0.0
    for n in range(3, 201):
        closed = ro.ring_closed_form(n)
        s = ro.spectral_summary(ro.graphs.ring(n))
        for key in ("lambda_1", "lambda_max", "sigma", "eta_star", "rate_eta_star"):
            worst = max(worst, abs(closed[key] - getattr(s, key)))
    assert worst < 1e-12


def test_table1_limits_approach_the_exact_values():
    for n in (1000, 1001):
        exact, limit = ro.ring_closed_form(n), ro.ring_closed_form(n, asymptotic=True)
        for key in exact:
            assert limit[key] == pytest.approx(exact[key], rel=1e-5, abs=1e-10)


def test_ring_eigenvalues_of_f0_are_cosines():
    n = 12
    F0 = ro.Problem.simulate(ro.graphs.ring(n)).distributed.F0.toarray()
    expected = np.sort(np.cos(4 * (math.pi / (2 * n)) * np.arange(n)))  # eq. (27)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(F0).real), expected, atol=1e-12)


# Table II of the paper: (graph, diameter, eta*, r_0, r_eta*) to the printed 4 digits.
TABLE_II_FIXED = [
    ("complete:36", 1, 0.0278, 0.0286, 0.0),
    ("circulant:36:1,2", 9, 0.0, 0.9623, None),
    ("paper-cayley36", 6, 0.0557, 1.0, 0.8885),
]


@pytest.mark.parametrize(("spec", "phi", "eta", "r0", "r_eta"), TABLE_II_FIXED)
def test_table2_fixed_rows_match_the_paper(spec, phi, eta, r0, r_eta):
    s = ro.spectral_summary(ro.graphs.from_spec(spec))
    assert s.diameter == phi
    assert round(s.eta_star, 4) == eta
    assert round(s.rate_sigma0, 4) == r0
    if r_eta is None:  # the paper prints '-' where eta* = 0 and r_eta* = r_0
        assert s.rate_eta_star == s.rate_sigma0
    else:
        assert round(s.rate_eta_star, 4) == r_eta


def test_bipartite_graphs_have_lambda_max_two_and_sigma0_rate_one():
    for G in (
        ro.graphs.ring(10),
        ro.graphs.paper_bipartite5(),
        ro.graphs.hypercube(4),
        ro.graphs.complete_bipartite(2, 5),
    ):
        s = ro.spectral_summary(G)
        assert s.is_bipartite
        assert s.lambda_max == pytest.approx(2.0, abs=1e-12)
        assert s.rate_sigma0 == pytest.approx(1.0, abs=1e-12)
        # Remark 3: eta* = l_1 / (2 + l_1) on bipartite graphs
        assert s.eta_star == pytest.approx(s.lambda_1 / (2 + s.lambda_1), abs=1e-12)


def test_eta_star_minimises_the_rate_over_a_grid():
    for G in (
        ro.graphs.paper_regular8(),
        ro.graphs.erdos_renyi(40, 0.3, seed=1),
        ro.graphs.paper_bipartite5(),
    ):
        s = ro.spectral_summary(G)
        grid = np.linspace(0, 0.999, 2000)
        assert s.rate_eta_star <= min(s.rate(eta) for eta in grid) + 1e-12


def test_rate_matches_the_dense_spectrum_of_f_eta():
    G = ro.graphs.erdos_renyi(25, 0.3, seed=2)
    s = ro.spectral_summary(G)
    F0 = ro.Problem.simulate(G).distributed.F0.toarray()
    for eta in (0.0, 0.2, s.eta_star):
        values = np.sort(np.abs(np.linalg.eigvals(eta * np.eye(25) + (1 - eta) * F0)))
        assert s.rate(eta) == pytest.approx(values[-2], abs=1e-10)


@pytest.mark.parametrize(
    "spec",
    [
        "ring:1500",
        "ring:1501",
        "grid:30:50",
        "regular:1500:3:seed=2",
        "er:1200:0.01:seed=1",
        "ws:1200:4:0.1:seed=3",
    ],
)
def test_sparse_path_matches_dense(spec):
    G = ro.graphs.from_spec(spec)
    dense = ro.spectral_summary(G, method="dense")
    sparse = ro.spectral_summary(G, method="sparse")
    assert sparse.lambda_1 == pytest.approx(dense.lambda_1, rel=1e-8)
    assert sparse.lambda_max == pytest.approx(dense.lambda_max, rel=1e-10)
    assert sparse.method.startswith("sparse")


def test_diameter_bound_on_large_graphs_is_a_lower_bound():
    G = ro.graphs.grid(20, 30)
    exact = ro.spectral_summary(G, diameter="exact")
    bound = ro.spectral_summary(G, diameter="bound")
    assert exact.diameter == nx.diameter(G) == 48
    assert bound.diameter <= exact.diameter
    assert not bound.diameter_exact


def test_weighted_problem_uses_its_own_laplacian():
    G = ro.graphs.paper_regular8()
    meas = {(u, v): 0.0 for u, v in G.edges}
    heavy = dict.fromkeys(meas, 1.0)
    heavy[next(iter(meas))] = 50.0
    unweighted = ro.spectral_summary(ro.Problem.from_measurements(G, meas))
    weighted = ro.spectral_summary(ro.Problem.from_measurements(G, meas, heavy))
    assert unweighted.lambda_1 == pytest.approx(ro.spectral_summary(G).lambda_1, abs=1e-12)
    assert weighted.lambda_1 != pytest.approx(unweighted.lambda_1, abs=1e-3)


@st.composite
def connected_graphs(draw):
    n = draw(st.integers(3, 14))
    seed = draw(st.integers(0, 10**6))
    p = draw(st.floats(0.15, 0.9))
    rng = np.random.default_rng(seed)
    G = (
        nx.random_labeled_tree(n, seed=seed)
        if hasattr(nx, "random_labeled_tree")
        else nx.random_tree(n, seed=seed)
    )
    for i in range(n):
        for j in range(i + 1, n):
            if rng.random() < p:
                G.add_edge(i, j)
    return G


def test_eq25_fails_on_a_non_regular_graph_so_it_is_not_reported():
    """Found by the property test below: the paper's eq. (24)-(25) assume regularity."""
    s = ro.spectral_summary(ro.graphs.path(3))
    assert s.diameter == 2 and s.rate_eta_star == pytest.approx(1 / 3)
    assert ro.spectral.diameter_rate_bound(3, 2) == pytest.approx(0.5)  # > r_eta*: no bound
    assert s.rate_lower_bound is None


@given(st.integers(4, 40), st.integers(3, 6), st.integers(0, 10**6))
def test_eq25_holds_on_regular_graphs(n, d, seed):
    if n * d % 2 or d >= n:
        return
    s = ro.spectral_summary(ro.graphs.random_regular(n, d, seed=seed))
    if s.diameter == 1:  # complete: eq. (25) undefined
        assert s.rate_lower_bound is None
        return
    assert s.rate_eta_star >= s.rate_lower_bound - 1e-12


@given(connected_graphs())
def test_rates_follow_eq22_and_eq23(G):
    s = ro.spectral_summary(G)
    if s.sigma > 1:  # eq. (23)
        expected = (s.lambda_max - s.lambda_1) / (s.lambda_max + s.lambda_1)
        assert s.rate_eta_star == pytest.approx(expected, abs=1e-12)
    else:
        assert s.eta_star == 0 and s.rate_eta_star == pytest.approx(1 - s.lambda_1, abs=1e-12)
