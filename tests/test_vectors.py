"""Vector states (relative positions in R^2, R^3), checked against numpy's lstsq."""

import networkx as nx
import numpy as np
import pytest
from references import lstsq

import relest_opt as ro
from relest_opt.core.certify import CheckKey
from relest_opt.core.registry import least_squares_solvers

SOLVERS = ["sparse-direct", "pinv", "cg", "amg-cg", "lsqr", "sigma-eta", "cvxpy-clarabel"]


def _problem(d=2, seed=0):
    graph = nx.connected_watts_strogatz_graph(40, 4, 0.3, seed=seed)
    rng = np.random.default_rng(seed)
    values = {e: rng.normal(size=d).tolist() for e in graph.edges}
    weights = {e: float(rng.uniform(0.2, 5.0)) for e in graph.edges}
    return ro.Problem.from_measurements(graph, values, weights)


@pytest.mark.parametrize("name", [s for s in SOLVERS if ro.registry()[s].available])
def test_vector_estimates_match_lstsq_coordinate_by_coordinate(name):
    problem = _problem()
    solution = ro.solve(problem, name)
    assert solution.converged, solution.message
    assert solution.x.shape == (problem.n, 2)
    x = solution.x - solution.x.mean(axis=0)
    expected = lstsq(problem)
    np.testing.assert_allclose(x, expected - expected.mean(axis=0), rtol=0, atol=1e-6)


def test_a_factorization_is_built_once_for_all_coordinates():
    problem = _problem(d=3)
    assert ro.solve(problem, "sparse-direct").info["builds"] == 1
    assert ro.solve(problem, "cg").info["builds"] == 1
    assert ro.solve(problem, "sigma-eta").info["builds"] == 3  # its u depends on the data


def test_the_coordinates_share_what_depends_on_the_graph_alone():
    """The certificate's spanning tree and the graph's constants are computed once for all
    coordinates (they share ``L``); what depends on the measured values (the rounding scale
    of ``x~``) is each coordinate's own, and every coordinate's bound equals a fresh scalar
    problem's."""
    problem = ro.Problem.simulate(ro.graphs.index_from_spec("grid:40:40"), seed=1, dim=2)
    first, second = problem.coordinate(0), problem.coordinate(1)
    x = ro.solve(first, "sparse-direct").x
    ro.error_bound(first, x)
    assert second.known(CheckKey.TREE) is not None
    assert second.known(CheckKey.XT_SIZE) is None
    alone = ro.Problem.from_arrays(
        problem.src, problem.dst, problem.values[:, 1], problem.weights, n=problem.n
    )
    y = ro.solve(alone, "cg", tol=1e-6).x  # a residual well above round-off
    assert ro.error_bound(second, y).value == pytest.approx(ro.error_bound(alone, y).value)
    solution = ro.solve(problem, "auto")
    assert solution.converged and solution.info["builds"] == 1


def test_simulated_vector_problems_with_anchors_and_agreement():
    problem = ro.Problem.simulate(ro.graphs.index_from_spec("grid:8"), seed=2, dim=3)
    assert problem.true_states.shape == (64, 3) and problem.values.shape == (224, 3)
    a, b = ro.solve(problem, "sparse-direct"), ro.solve(problem, "sigma-eta")
    check = ro.agreement(problem, a, b)
    assert check.agree and "coordinate 2" in check.explanation
    anchored = ro.Problem.simulate(ro.graphs.ring(9), seed=3, dim=2, anchors=[0])
    solution = ro.solve(anchored, "sparse-direct")
    assert solution.converged and np.array_equal(solution.x[0], anchored.true_states[0])


def test_the_uncertainty_is_the_same_for_every_coordinate():
    problem = _problem(d=2, seed=4)
    scalar = problem.coordinate(0)
    np.testing.assert_allclose(ro.uncertainty(problem).variance, ro.uncertainty(scalar).variance)


@pytest.mark.parametrize(
    "values, message",
    [
        ({(0, 1): [1.0, 2.0], (1, 2): 3.0}, "must all be numbers or all vectors"),
        ({(0, 1): [1.0, 2.0, 3.0, 4.0], (1, 2): [1.0, 2.0, 3.0, 4.0]}, "2 or 3 coordinates"),
        ({(0, 1): [1.0, float("nan")], (1, 2): [1.0, 2.0]}, "must be finite"),
    ],
)
def test_bad_vector_measurements_are_refused(values, message):
    with pytest.raises(ro.InvalidProblem, match=message):
        ro.Problem.from_measurements(nx.path_graph(3), values)


def test_scalar_anchors_on_vector_states_and_a_bad_dim_are_refused():
    values = {(0, 1): [1.0, 2.0], (1, 2): [3.0, 4.0]}
    with pytest.raises(ro.InvalidProblem, match="anchor values have"):
        ro.Problem.from_measurements(nx.path_graph(3), values, anchors={0: 1.0})
    with pytest.raises(ro.InvalidProblem, match="dim must be 1, 2 or 3"):
        ro.Problem.simulate(ro.graphs.ring(5), dim=4)


def test_a_real_geometric_graph_in_two_coordinates():
    pytest.importorskip("pygsp")
    from relest_opt import datasets

    problem = datasets.load("minnesota", coordinate="xy")
    solution = ro.solve(problem, "sparse-direct")
    assert solution.converged and solution.x.shape == (problem.n, 2)
    error = (solution.x - solution.x.mean(0)) - (problem.true_states - problem.true_states.mean(0))
    sigma = problem.origin["noise_sigma"]
    assert np.sqrt(np.mean(error**2)) < 10 * sigma  # within what the covariance predicts


def test_every_solver_that_solves_a_coordinate_solves_the_vector_problem():
    problem = _problem(d=2, seed=5)
    expected = lstsq(problem)
    expected -= expected.mean(axis=0)
    for name in least_squares_solvers():  # the robust ones estimate something else
        if not ro.registry()[name].available or name == "gossip-edge":  # 10^5 ticks each
            continue
        if not ro.solve(problem.coordinate(0), name).converged:
            continue
        solution = ro.solve(problem, name)
        assert solution.x.shape == (problem.n, 2), name
        if solution.converged:
            x = solution.x - solution.x.mean(axis=0)
            np.testing.assert_allclose(x, expected, rtol=0, atol=1e-5, err_msg=name)
        else:  # only a coordinate the solver itself could not finish
            assert solution.info["coordinates"].count("converged") < 2, name
