"""Simulated gross errors (issue 14, part 1): seeded, documented, remembered."""

import numpy as np
import pytest

import relest_opt as ro


def test_outliers_replace_a_fraction_of_the_noise_and_are_remembered():
    clean = ro.Problem.simulate(ro.graphs.ring(60), seed=4)
    dirty = ro.Problem.simulate(ro.graphs.ring(60), seed=4, outliers=0.1, outlier_scale=5.0)
    mask = dirty.outlier_mask
    assert mask.sum() == 12 and dirty.origin["outliers"] == 12
    assert np.array_equal(clean.values[~mask], dirty.values[~mask])  # the rest unchanged
    exact = dirty.true_states[dirty.dst] - dirty.true_states[dirty.src]
    gross = dirty.values[mask] - exact[mask]
    assert np.all(np.abs(gross) <= 5.0) and np.abs(gross).max() > 1.0
    again = ro.Problem.simulate(ro.graphs.ring(60), seed=4, outliers=0.1, outlier_scale=5.0)
    assert np.array_equal(again.outlier_mask, mask) and np.array_equal(again.values, dirty.values)
    assert clean.outlier_mask is None
    assert np.array_equal(dirty.with_anchors({0: 0.0}).outlier_mask, mask)


def test_least_squares_spreads_an_outlier_over_the_graph():
    problem = ro.Problem.simulate(ro.graphs.ring(40), seed=1, outliers=0.05, outlier_scale=10.0)
    clean = ro.Problem.simulate(ro.graphs.ring(40), seed=1)
    error = ro.solve(problem, "sparse-direct").x - ro.solve(clean, "sparse-direct").x
    assert np.sum(np.abs(error) > 0.05) > 20  # most nodes moved by the gross errors


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"outliers": 1.5}, "outliers must be in"),
        ({"outliers": -0.1}, "outliers must be in"),
        ({"outliers": "a"}, "outliers must be a number"),
        ({"outliers": 0.1, "outlier_scale": 0.0}, "outlier_scale must be in"),
        ({"outliers": float("nan")}, "outliers must be in"),
    ],
)
def test_bad_outlier_arguments_are_refused(kwargs, message):
    with pytest.raises(ro.InvalidProblem, match=message):
        ro.Problem.simulate(ro.graphs.ring(6), seed=0, **kwargs)
