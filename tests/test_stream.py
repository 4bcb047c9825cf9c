"""``ro.Stream``: after every add, the estimate agrees with a batch sparse-direct solve of
everything received and is converged by the core; variances equal the batch exact method;
bad input leaves the stream unchanged."""

from __future__ import annotations

import numpy as np
import pytest

import relest_opt as ro
from relest_opt.core.errors import InvalidProblem


def batch(stream: ro.Stream, src: list, dst: list, values: list, weights: list) -> ro.Problem:
    """The batch problem built independently of the stream, from the measurements kept here."""
    where = {label: k for k, label in enumerate(stream.nodes)}
    return ro.Problem.from_arrays(
        [where[s] for s in src],
        [where[d] for d in dst],
        values,
        weights,
        nodes=list(stream.nodes),
    )


class Replay:
    """A stream and the plain lists of what it received, checked after each add."""

    def __init__(self, **kwargs) -> None:
        self.stream = ro.Stream(**kwargs)
        self.src: list = []
        self.dst: list = []
        self.values: list = []
        self.weights: list = []

    def add(self, src, dst, values, weights=None, nodes=None) -> None:
        weights = [1.0] * len(values) if weights is None else list(weights)
        self.stream.add(src, dst, values, weights, nodes=nodes)
        self.src += list(src)
        self.dst += list(dst)
        self.values += list(values)
        self.weights += weights

    def check(self, variances: bool = True) -> ro.Solution:
        problem = batch(self.stream, self.src, self.dst, self.values, self.weights)
        solution = self.stream.estimate()
        reference = ro.solve(problem, "sparse-direct")
        assert solution.converged, solution.message
        assert solution.error_bound is not None and solution.error_bound <= 1e-6
        assert ro.agreement(problem, reference, solution).agree
        assert np.max(np.abs(solution.x - reference.x)) <= 1e-6 * np.ptp(reference.x)
        if variances:
            exact = ro.uncertainty(problem, method="exact").variance
            got = self.stream.uncertainty()
            assert list(got) == list(self.stream.nodes)
            np.testing.assert_allclose(list(got.values()), exact, rtol=1e-8, atol=0)
        return solution


def test_grid_grown_row_by_row() -> None:
    rng = np.random.default_rng(0)
    width, rows = 8, 8
    truth = rng.normal(size=(rows, width))
    replay = Replay(nodes=[(0, j) for j in range(width)])
    for i in range(rows):
        joining = [] if i == 0 else [(i, j) for j in range(width)]
        src = [(i, j) for j in range(width - 1)] + ([(i - 1, j) for j in range(width)] if i else [])
        dst = [(i, j + 1) for j in range(width - 1)] + ([(i, j) for j in range(width)] if i else [])
        exact = [truth[d] - truth[s] for s, d in zip(src, dst, strict=True)]
        noisy = list(np.array(exact) + 0.1 * rng.normal(size=len(exact)))
        weights = list(rng.uniform(0.5, 2.0, size=len(exact)))
        replay.add(src, dst, noisy, weights, nodes=joining)
        replay.check()
    assert replay.stream.n == width * rows
    assert max(replay.stream.iterations) <= 2 * ro.Stream().refresh_after + 2


def test_ring_with_repeated_measurements_and_a_new_node() -> None:
    rng = np.random.default_rng(1)
    n = 30
    labels = [f"n{k}" for k in range(n)]
    replay = Replay(nodes=labels)
    src, dst = labels, labels[1:] + labels[:1]
    replay.add(src, dst, list(rng.normal(size=n)))
    first = replay.check()
    for step in range(12):  # one new measurement on an existing link each step
        k = int(rng.integers(n))
        replay.add([src[k]], [dst[k]], [float(rng.normal())], [float(rng.uniform(0.1, 10))])
        replay.check(variances=step % 4 == 0)
    assert not np.allclose(replay.stream.estimate().x, first.x)  # the repeats moved it
    replay.add(["n0", "n15"], ["joined", "joined"], [0.3, -0.2], nodes=["joined"])
    replay.check()
    assert replay.stream.nodes[-1] == "joined"


def test_initial_problem_and_a_batch_solver() -> None:
    problem = ro.Problem.simulate(ro.graphs.ring(12), seed=3)
    for solver in ("incremental", "cg"):
        stream = ro.Stream(problem, solver=solver)
        solution = stream.estimate()
        assert solution.converged
        assert ro.agreement(problem, ro.solve(problem, "sparse-direct"), solution).agree
        stream.add([0], [6], [problem.true_states[6] - problem.true_states[0]])
        assert stream.estimate().converged
        assert stream.n_measurements == problem.n_measurements + 1


@pytest.mark.parametrize(
    "bad",
    [
        {"src": [0], "dst": ["nowhere"], "values": [1.0]},  # unknown node, no nodes=
        {"src": [0], "dst": [1], "values": [float("nan")]},
        {"src": [0], "dst": [1], "values": [1.0], "weights": [0.0]},
        {"src": [0], "dst": [1], "values": [1.0], "weights": [-2.0]},
        {"src": [0, 1], "dst": [1, 2], "values": [1.0, 1.0], "weights": [1.0, np.inf]},
        {"src": [0, 2], "dst": [1, 2], "values": [1.0, 1.0]},  # a node paired with itself
        {"src": [0], "dst": [3], "values": [1.0], "nodes": [0]},  # a node added twice
    ],
)
def test_bad_input_leaves_the_stream_unchanged(bad: dict) -> None:
    problem = ro.Problem.simulate(ro.graphs.ring(10), seed=4)
    stream = ro.Stream(problem)
    before = stream.estimate()
    variances = stream.uncertainty([0, 5])
    with pytest.raises(InvalidProblem):
        stream.add(
            bad["src"], bad["dst"], bad["values"], bad.get("weights"), nodes=bad.get("nodes")
        )
    assert stream.n == problem.n and stream.n_measurements == problem.n_measurements
    after = stream.estimate()
    np.testing.assert_array_equal(after.x, before.x)
    assert stream.uncertainty([0, 5]) == variances
    stream.add([0], [5], [1.0])  # and it still takes good measurements
    assert stream.estimate().converged


def test_a_disconnected_stream_is_refused() -> None:
    stream = ro.Stream(nodes="abcd")
    stream.add(["a", "c"], ["b", "d"], [1.0, 2.0])
    with pytest.raises(InvalidProblem):
        stream.estimate()
    stream.add(["b"], ["c"], [0.5])
    assert stream.estimate().converged
