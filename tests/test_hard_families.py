"""The hard graph families (issue 15): counts in closed form, weights, and the same graph
from the networkx and the index-array builders."""

import numpy as np
import pytest
from references import lstsq

import relest_opt as ro
from relest_opt.graphs import from_spec, index_from_spec


def test_grid3_counts():
    g = index_from_spec("grid3:3:4:5")
    assert (g.n, g.m) == (60, 2 * 4 * 5 + 3 * 3 * 5 + 3 * 4 * 4)


def test_weighted_grids():
    g = index_from_spec("wgrid:30:30:spread=100:seed=2")
    assert g.weights.min() >= 1 / 100 and g.weights.max() <= 100
    assert abs(np.log(g.weights).mean()) < 0.3  # log-uniform around 1
    a = index_from_spec("aniso:5:7:ratio=50")
    vertical = np.abs(a.edge_v - a.edge_u) == 7
    assert np.all(a.weights[vertical] == 50) and np.all(a.weights[~vertical] == 1)


def test_a_weighted_family_simulates_weighted_measurements():
    problem = ro.Problem.simulate(index_from_spec("wgrid:12:12:spread=1000"), seed=0)
    g = problem.structure
    np.testing.assert_array_equal(problem.weights, np.concatenate([g.weights, g.weights]))
    solution = ro.solve(problem, "sparse-direct")
    expected = lstsq(problem)
    np.testing.assert_allclose(
        solution.x - solution.x.mean(), expected - expected.mean(), atol=1e-8
    )
    nx_problem = ro.Problem.simulate(from_spec("wgrid:12:12:spread=1000"), seed=0)
    np.testing.assert_array_equal(np.sort(nx_problem.weights), np.sort(problem.weights))


def test_power_law_planar_and_geometric_families():
    ba = index_from_spec("ba:10000:2:seed=1")
    degrees = np.bincount(np.r_[ba.edge_u, ba.edge_v])
    assert 0.97 * 2 * 10000 < ba.m <= 2 * 10000
    assert 0.3 * 2 * 100 < degrees.max() < 3 * 2 * 100  # hubs of degree ~ m sqrt(n)
    delaunay = index_from_spec("delaunay:2000:seed=3")
    assert 2.9 * 2000 < delaunay.m <= 3 * 2000 - 6  # a triangulation: m = 3n - 3 - hull
    rgg = index_from_spec("rgg:20000:8:seed=4")
    assert rgg.n <= 20000 and abs(2 * rgg.m / rgg.n - 8) < 0.8  # boundary lowers it a bit


def test_chimera_and_ribbon():
    g = index_from_spec("chimera:5000:seed=7")
    assert g.n == 5000 and g.weights.max() / g.weights.min() > 1e4
    assert index_from_spec("ribbon:4:100").m == 4 * 99 + 3 * 100


@pytest.mark.parametrize(
    "spec",
    [
        "grid3:3:3:3",
        "wgrid:6:6",
        "aniso:4:6",
        "ba:200:3",
        "delaunay:100",
        "chimera:400",
        "rgg:300:7",
    ],
)
def test_the_networkx_and_array_builders_agree(spec):
    index, graph = index_from_spec(spec), from_spec(spec)
    ours = {(min(u, v), max(u, v)) for u, v in zip(index.edge_u, index.edge_v, strict=True)}
    assert ours == {(min(u, v), max(u, v)) for u, v in graph.edges}


@pytest.mark.parametrize(
    "spec, message",
    [
        ("ba:5:5", "m=5 must be below n=5"),
        ("wgrid:4:4:spread=0.5", "spread must be a number > 1"),
        ("rgg:100:500", "deg must be a number"),
        ("ribbon:10:3", "rows .* must not exceed cols"),
        ("chimera:10", "n must be an integer >= 40"),
    ],
)
def test_bad_arguments_are_refused(spec, message):
    with pytest.raises(ro.InvalidProblem, match=message):
        index_from_spec(spec)
