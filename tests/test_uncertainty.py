"""ro.uncertainty against the dense pseudo-inverse, the dense reduced inverse, and GTSAM."""

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from references import information as _information

import relest_opt as ro
from relest_opt.core.linalg import spd_lu
from relest_opt.quality.selected_inverse import inverse_diagonal


def _weighted(graph, seed=0, both=0.3):
    """Random weights; some edges measured in both directions (parallel measurements)."""
    rng = np.random.default_rng(seed)
    values, weights = {}, {}
    for u, v in graph.edges:
        pairs = [(u, v), (v, u)] if rng.random() < both else [(u, v)]
        for pair in pairs:
            values[pair], weights[pair] = float(rng.normal()), float(rng.uniform(0.1, 10.0))
    return ro.Problem.from_measurements(graph, values, weights)


GRAPHS = {
    "barabasi-albert": nx.barabasi_albert_graph(60, 2, seed=1),
    "grid": nx.convert_node_labels_to_integers(nx.grid_2d_graph(6, 9)),
    "lollipop": nx.lollipop_graph(8, 12),
    "erdos-renyi": nx.connected_watts_strogatz_graph(50, 4, 0.3, seed=2),
}


@pytest.mark.parametrize("name", sorted(GRAPHS))
def test_exact_variance_is_the_pseudo_inverse_diagonal(name):
    problem = _weighted(GRAPHS[name])
    result = ro.uncertainty(problem)
    expected = np.diag(np.linalg.pinv(_information(problem), hermitian=True))
    assert result.gauge == "min-norm"
    np.testing.assert_allclose(result.variance, expected, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", sorted(GRAPHS))
def test_exact_variance_with_anchors_is_the_reduced_inverse(name):
    problem = _weighted(GRAPHS[name], seed=3)
    anchors = [problem.nodes[0], problem.nodes[7]]
    result = ro.uncertainty(problem, anchors=anchors)
    J = _information(problem)
    free = [i for i in range(problem.n) if problem.nodes[i] not in anchors]
    expected = np.zeros(problem.n)
    expected[free] = np.diag(np.linalg.inv(J[np.ix_(free, free)]))
    assert result.gauge == "anchored" and result.anchors == tuple(anchors)
    np.testing.assert_allclose(result.variance, expected, rtol=0, atol=1e-10)


def test_selected_inversion_matches_the_dense_inverse_on_a_grid_factor():
    problem = ro.Problem.simulate(ro.graphs.index_from_spec("grid:30"), seed=1)
    M = (2.0 * problem.normal.L)[1:, 1:]
    expected = np.diag(np.linalg.inv(M.toarray()))
    np.testing.assert_allclose(inverse_diagonal(M), expected, rtol=1e-11)


def test_effective_resistance_and_covariance_match_the_pseudo_inverse():
    problem = _weighted(GRAPHS["lollipop"], seed=4)
    S = np.linalg.pinv(_information(problem), hermitian=True)
    i, j = problem.nodes.index(3), problem.nodes.index(17)
    expected = S[i, i] + S[j, j] - 2 * S[i, j]
    assert ro.effective_resistance(problem, 3, 17) == pytest.approx(expected, rel=1e-10)
    pairs = [(3, 17), (3, 3), (17, 0)]
    index = [(problem.nodes.index(u), problem.nodes.index(v)) for u, v in pairs]
    np.testing.assert_allclose(
        ro.covariance(problem, pairs), [S[a, b] for a, b in index], rtol=0, atol=1e-12
    )


def test_the_estimate_states_error_bars_that_cover_the_exact_variance():
    problem = ro.Problem.simulate(ro.graphs.index_from_spec("grid:100"), seed=2)
    exact = ro.uncertainty(problem).variance
    for anchors in (None, [0]):
        exact = ro.uncertainty(problem, anchors=anchors).variance
        estimate = ro.uncertainty(problem, "estimate", anchors=anchors, probes=200, seed=5)
        free = exact > 0
        z = np.abs(estimate.variance - exact)[free] / estimate.error[free]
        assert np.mean(z <= 3.0) >= 0.99, np.quantile(z, [0.5, 0.99])
        assert np.median(np.abs(estimate.variance - exact)[free] / exact[free]) < 0.1


def test_matches_gtsam_marginals_with_a_tight_prior_on_the_anchor():
    gtsam = pytest.importorskip("gtsam")
    problem = _weighted(GRAPHS["barabasi-albert"], seed=6)
    anchor, sigma = problem.nodes[0], 1e-6
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for s, d, y, w in zip(problem.src, problem.dst, problem.values, problem.weights, strict=True):
        noise = gtsam.noiseModel.Isotropic.Precision(1, float(w))
        graph.add(gtsam.BetweenFactorDouble(int(s), int(d), float(y), noise))
    graph.add(
        gtsam.PriorFactorDouble(0, 0.0, gtsam.noiseModel.Isotropic.Sigma(1, sigma))
    )  # node index 0 is problem.nodes[0]
    for k in range(problem.n):
        values.insert(k, 0.0)
    marginals = gtsam.Marginals(graph, values)
    theirs = np.array([marginals.marginalCovariance(k)[0, 0] for k in range(problem.n)])
    ours = ro.uncertainty(problem, anchors=[anchor]).variance
    np.testing.assert_allclose(ours, theirs - sigma**2, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"method": "dense"}, "method must be one of exact, estimate"),
        ({"method": "estimate", "probes": 1}, "probes must be an integer >= 2"),
        ({"anchors": ["nope"]}, "nope"),
        ({"anchors": 5}, "anchors must be a list of node labels"),
    ],
)
def test_bad_arguments_are_refused(kwargs, message):
    problem = ro.Problem.simulate(ro.graphs.ring(6), seed=0)
    with pytest.raises(ro.InvalidProblem, match=message):
        ro.uncertainty(problem, **kwargs)


def test_every_node_an_anchor_is_refused():
    problem = ro.Problem.simulate(ro.graphs.ring(4), seed=0)
    with pytest.raises(ro.InvalidProblem, match="every node is an anchor"):
        ro.uncertainty(problem, anchors=list(problem.nodes))


def test_the_compiled_and_numpy_recurrences_agree():
    from relest_opt.quality import selected_inverse

    pytest.importorskip("numba")
    problem = _weighted(GRAPHS["barabasi-albert"], seed=7)
    M = sp.csc_array(_information(problem)[1:, 1:])
    lu = spd_lu(M)
    lower, d = sp.csc_array(lu.L), lu.U.diagonal()
    lower.sort_indices()
    fast = selected_inverse.takahashi(lower, d, compiled=True)
    plain = selected_inverse.takahashi(lower, d, compiled=False)
    np.testing.assert_allclose(fast[0], plain[0], rtol=1e-13)
    np.testing.assert_allclose(fast[1], plain[1], rtol=1e-12, atol=1e-14)


def test_the_iterative_probes_used_at_scale_give_the_same_estimate(monkeypatch):
    # above FACTOR_MAX_NODES each probe is one iterative solve (apxchol-pcg or cg; Jacobi CG
    # with anchors): forced here on a small grid, against the factorized probes
    from relest_opt.quality import uncertainty as module

    problem = ro.Problem.simulate(ro.graphs.index_from_spec("grid:20"), seed=3)
    for anchors in (None, [0]):
        factored = ro.uncertainty(problem, "estimate", anchors=anchors, probes=50, seed=1)
        monkeypatch.setattr(module, "FACTOR_MAX_NODES", 10)
        iterative = ro.uncertainty(problem, "estimate", anchors=anchors, probes=50, seed=1)
        monkeypatch.setattr(module, "FACTOR_MAX_NODES", 200_000)
        np.testing.assert_allclose(iterative.variance, factored.variance, rtol=1e-6, atol=1e-9)


def test_uncertainty_gives_standard_deviations_by_label_without_the_nodes():
    """``std`` is the root of the variance, and ``by_label()`` names the problem's own
    labels (path 0-1-2-3 with unit noise, anchored at "a": the resistances 0, 1, 2, 3)."""
    graph = ro.graphs.path(4)
    labelled = {(u, v): 0.1 for u, v in graph.edges}
    names = {0: "a", 1: "b", 2: "c", 3: "d"}
    measurements = {(names[u], names[v]): value for (u, v), value in labelled.items()}
    prob = ro.Problem.from_measurements(
        nx.relabel_nodes(graph, names), measurements, anchors={"a": 0.0}
    )
    result = ro.uncertainty(prob)
    assert result.by_label() == pytest.approx({"a": 0.0, "b": 1.0, "c": 2.0, "d": 3.0})
    assert result.by_label(std=True)["d"] == pytest.approx(3.0**0.5)
    np.testing.assert_allclose(result.std**2, result.variance)
    with pytest.raises(ro.InvalidProblem, match="3 labels for 4 nodes"):
        result.by_label(["a", "b", "c"])
