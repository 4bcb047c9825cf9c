"""The field's own frameworks (GTSAM, Ceres, g2o) as solvers, against numpy's lstsq."""

import numpy as np
import pytest

import relest_opt as ro
from relest_opt.core.registry import registered_names

FRAMEWORKS = [n for n in registered_names() if any(k in n for k in ("gtsam", "ceres", "g2o"))]


def test_every_framework_is_registered():
    assert {"gtsam-gn", "gtsam-lm", "gtsam-elimination", "gtsam-pcg", "ceres", "g2o"} <= set(
        FRAMEWORKS
    )


def _weighted_one_way_problem():
    graph = ro.graphs.erdos_renyi(25, 0.2, seed=7)
    rng = np.random.default_rng(7)
    pairs = [(u, v) if k % 3 else (v, u) for k, (u, v) in enumerate(graph.edges)]
    pairs += [(v, u) for u, v in list(graph.edges)[::4]]  # some edges in both directions
    pairs = list(dict.fromkeys(pairs))
    values = {pair: float(rng.normal()) for pair in pairs}
    weights = {pair: float(rng.uniform(0.2, 5.0)) for pair in pairs}
    return ro.Problem.from_measurements(graph, values, weights), pairs, values, weights


@pytest.mark.parametrize("name", FRAMEWORKS)
def test_each_framework_agrees_with_lstsq_on_weighted_one_way_measurements(name):
    info = ro.registry()[name]
    if not info.available:
        pytest.skip(info.reason)
    problem, pairs, values, weights = _weighted_one_way_problem()
    assert len(set(dict(problem.structure.adjacency.todok()).values())) == 1  # unweighted
    index = problem.structure.index
    C = np.zeros((len(pairs), problem.n))
    for k, (i, j) in enumerate(pairs):
        C[k, index[i]], C[k, index[j]] = 1.0, -1.0
    root = np.sqrt([weights[p] for p in pairs])
    y = np.array([values[p] for p in pairs])
    expected = np.linalg.lstsq(root[:, None] * C, -root * y, rcond=None)[0]
    solver = ro.get_solver(name)
    sol = ro.solve(problem, name, **solver.tight_options)
    assert sol.converged, sol.message
    assert np.allclose(sol.x, expected - expected.mean(), atol=1e-8)
    assert abs(sol.x.mean()) < 1e-12  # the pinned gauge shifted to the minimum-norm one
