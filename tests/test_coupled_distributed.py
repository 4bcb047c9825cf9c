"""The Sigma_eta family on coupled vector states (d x d informations): the block view, the
block spectrum, the limits and the rates, checked against dense matrices built here from
``references.block_system`` (not from the core's views) and numpy's dense lstsq."""

import networkx as nx
import numpy as np
import pytest
import scipy.linalg
from references import block_lstsq, block_system
from test_coupled import coupled, informations

import relest_opt as ro
from relest_opt.bench.measures import convergence

SCHEMES = ["sigma0", "sigma-eta", "over-relaxation", "heavy-ball", "chebyshev"]


def dense_blocks(problem, info):
    """``L_b`` and its block diagonal ``D_b`` (dense, from the whitened block rows)."""
    A, b = block_system(problem, info)
    L = 0.5 * A.T @ A
    d, n = problem.dim, problem.n
    mask = np.kron(np.eye(n), np.ones((d, d))) > 0
    return L, np.where(mask, L, 0.0), A.T @ b


def block_spectrum(problem, info):
    """The eigenvalues of ``D_b^-1 L_b`` (those of the block normalized Laplacian), by the
    generalized symmetric eigenproblem ``L_b v = l D_b v``."""
    L, D, _ = dense_blocks(problem, info)
    return scipy.linalg.eigh(L, D, eigvals_only=True)


def on_graph(graph, d, seed=0, anchors=None):
    """Every edge of ``graph`` measured once, random non-isotropic informations."""
    rng = np.random.default_rng(seed)
    edges = np.array(graph.edges)
    info = informations(rng, len(edges), d)
    values = rng.normal(size=(len(edges), d))
    problem = ro.Problem.from_arrays(edges[:, 0], edges[:, 1], values, info, anchors=anchors)
    return problem, info


@pytest.mark.parametrize("d", [2, 3])
def test_the_block_view_and_spectrum_are_the_dense_ones(d):
    problem, info = coupled(d, seed=30 + d)
    L, D, xt = dense_blocks(problem, info)
    view = problem.distributed
    np.testing.assert_allclose(view.F0.toarray(), np.linalg.solve(D, D - L), atol=1e-12)
    np.testing.assert_allclose(view.u0, 0.5 * np.linalg.solve(D, xt), atol=1e-12)
    values = block_spectrum(problem, info)
    assert np.all(np.abs(values[:d]) < 1e-10) and values[d] > 1e-3  # the d translations
    lam1, lam_max = values[d], values[-1]
    for method in ("dense", "sparse"):
        s = ro.spectral_summary(problem, method=method)
        assert s.lambda_1 == pytest.approx(lam1, rel=1e-9)
        assert s.lambda_max == pytest.approx(lam_max, rel=1e-9)
    sigma = 0.5 * (lam1 + lam_max)  # eqs. (22)-(23)
    assert s.eta_star == pytest.approx(max(0.0, 1.0 - 1.0 / sigma), abs=1e-12)
    rate = np.max(np.abs(s.eta_star + (1 - s.eta_star) * (1 - values[d:])))
    assert s.rate_eta_star == pytest.approx(rate, rel=1e-9)


def test_the_block_spectrum_by_shift_invert_on_a_geometric_graph():
    problem, info = on_graph(nx.cycle_graph(61), 2, seed=4)  # odd: not bipartite
    s = ro.spectral_summary(problem, method="sparse")
    assert "shift-invert" in s.method
    values = block_spectrum(problem, info)
    assert s.lambda_1 == pytest.approx(values[2], rel=1e-8)
    assert s.lambda_max == pytest.approx(values[-1], rel=1e-8)


def test_spectral_bounds_bracket_the_block_spectrum():
    graph = nx.connected_watts_strogatz_graph(320, 4, 0.3, seed=1)  # above the dense 300
    problem, _ = on_graph(graph, 2, seed=5)
    bounds, exact = ro.spectral_bounds(problem), ro.spectral_summary(problem)
    assert bounds.steps > 0 and bounds.lambda_max >= exact.lambda_max * (1 - 1e-9)
    assert 0.5 * exact.lambda_1 <= bounds.lambda_1 <= 1.05 * exact.lambda_1


@pytest.mark.parametrize("name", SCHEMES)
def test_the_raw_estimate_is_the_block_degree_weighted_limit(name):
    """From x0 = 0 every scheme keeps sum_i D_i x_i = 0: its limit is the minimum-norm
    optimum translated by -(sum_i D_i)^-1 sum_i D_i x*_i (D_i from the dense blocks)."""
    problem, info = coupled(2, seed=40)
    x_star = block_lstsq(problem, info)
    _, D, _ = dense_blocks(problem, info)
    n, d = problem.n, 2
    Di = D.reshape(n, d, n, d)[np.arange(n), :, np.arange(n), :]
    shift = -np.linalg.solve(Di.sum(axis=0), np.einsum("iab,ib->a", Di, x_star))
    assert np.abs(shift).max() > 1e-3  # not the minimum-norm gauge
    solution = ro.solve(problem, name, tol=1e-12)
    assert solution.converged, solution.message
    assert solution.gauge == "degree-weighted"
    np.testing.assert_allclose(solution.x, x_star + shift, rtol=0, atol=1e-9)
    check = ro.agreement(problem, x_star, solution)
    assert check.agree and check.predicted_offset == pytest.approx(check.gauge_offset, abs=1e-9)


@pytest.mark.parametrize("d", [2, 3])
def test_sigma_eta_optimal_measures_its_planned_rate(d):
    problem, info = coupled(d, seed=5)  # sigma > 1 here: eta* > 0
    x_star = block_lstsq(problem, info)
    values = block_spectrum(problem, info)
    lam1, lam_max = values[d], values[-1]
    measured = convergence(problem, "sigma-eta", {}, lambda: x_star)
    planned = measured.info["predicted_rate"]
    assert measured.solution.info["eta"] > 0
    assert planned == pytest.approx((lam_max - lam1) / (lam_max + lam1), rel=1e-9)  # eq. (23)
    assert measured.info["measured_rate"] == pytest.approx(planned, rel=2e-3)


@pytest.mark.parametrize("name", ["over-relaxation", "heavy-ball", "chebyshev"])
def test_the_accelerated_schemes_measure_their_planned_rates(name):
    problem, info = coupled(3, seed=5)
    rates = convergence(problem, name, {}, lambda: block_lstsq(problem, info)).info
    assert rates["measured_rate"] == pytest.approx(rates["predicted_rate"], rel=0.02)


def test_a_given_eta_converges_at_the_rate_of_the_block_spectrum():
    problem, info = coupled(2, seed=22)
    values = block_spectrum(problem, info)
    limit = problem.distributed.limit(block_lstsq(problem, info))
    sol = ro.solve(problem, "sigma-eta", eta=0.3, max_iter=350, record_states=True, tol=1e-300)
    errors = np.linalg.norm((sol.trace.states - limit).reshape(351, -1), axis=1)
    measured = (errors[350] / errors[100]) ** (1 / 250)
    expected = np.max(np.abs(0.3 + 0.7 * (1 - values[2:])))
    assert measured == pytest.approx(expected, rel=1e-3)


@pytest.mark.parametrize("d", [2, 3])
def test_anchored_agents_hold_their_values_on_a_bipartite_graph(d):
    """Sigma_0 oscillates on a bipartite graph without anchors; held anchors make the block
    Jacobi iteration converge (2 D_b - L_b is definite on the free nodes)."""
    graph = nx.convert_node_labels_to_integers(nx.grid_2d_graph(5, 6))
    anchors = {0: [1.0] * d, 17: [0.0, -0.5, 0.5][:d]}
    problem, info = on_graph(graph, d, seed=d, anchors=anchors)
    assert problem.is_bipartite
    assert ro.spectral_summary(problem).lambda_max == pytest.approx(2.0)
    expected = block_lstsq(problem, info)
    for name in ("sigma0", "sigma-eta"):
        solution = ro.solve(problem, name, tol=1e-11, max_iter=20_000)
        assert solution.converged, (name, solution.message)
        np.testing.assert_allclose(solution.x, expected, rtol=0, atol=1e-8)
        np.testing.assert_array_equal(solution.x[[0, 17]], [anchors[0], anchors[17]])


def test_sigma0_on_a_bipartite_coupled_graph_says_why_it_does_not_converge():
    graph = nx.convert_node_labels_to_integers(nx.grid_2d_graph(4, 5))
    problem, _ = on_graph(graph, 2, seed=1)
    solution = ro.solve(problem, "sigma0", max_iter=300)
    assert solution.status is ro.Status.NOT_CONVERGED and "bipartite" in solution.message
    with pytest.raises(ro.InvalidOption, match="bipartite"):
        ro.solve(problem, "sigma-eta", eta=0.0)
    assert ro.solve(problem, "sigma-eta", tol=1e-10).converged


def test_a_start_of_shape_n_by_d_is_taken():
    problem, info = coupled(3, seed=8)
    x0 = np.random.default_rng(0).normal(size=(problem.n, 3))
    solution = ro.solve(problem, "heavy-ball", x0=x0, tol=1e-12)
    assert solution.converged
    expected = problem.distributed.limit(block_lstsq(problem, info), x0)
    np.testing.assert_allclose(solution.x, expected, rtol=0, atol=1e-9)
