"""Data sets that ship with packages: GTSAM's pose graphs and pygsp's geometric graphs."""

import importlib.util
import warnings

import numpy as np
import pytest

import relest_opt as ro
from relest_opt import datasets


def _needs(package):
    return pytest.mark.skipif(
        importlib.util.find_spec(package) is None, reason=f"{package} is not installed"
    )


@_needs("gtsam")
def test_w10000_loads_as_the_pose_graph_its_file_holds():
    problem = datasets.load("w10000")
    assert (problem.n, problem.n_measurements) == (10_000, 64_311)
    assert problem.origin["skipped"] == {"EQUIV": 5875} and "BSD" in problem.origin["licence"]
    sol = ro.solve(problem, "auto")
    assert sol.converged
    y = datasets.load("w10000", coordinate="y")
    assert not np.allclose(y.values, problem.values)


@_needs("pygsp")
def test_minnesota_states_are_pygsps_coordinates():
    from pygsp import graphs

    problem = datasets.load("minnesota", seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        coords = graphs.Minnesota().coords
    assert problem.n == 2642 and np.array_equal(problem.true_states, coords[:, 0])
    noise = problem.values - (problem.true_states[problem.dst] - problem.true_states[problem.src])
    assert noise.std() == pytest.approx(problem.origin["noise_sigma"], rel=0.1)
    assert ro.solve(problem, "auto").converged


def test_every_dataset_says_where_it_comes_from_and_refuses_what_is_missing(monkeypatch):
    for name in datasets.names():
        dataset = datasets.info(name)
        assert dataset.package and dataset.file and dataset.licence
    with pytest.raises(ro.InvalidProblem, match="unknown data set 'nope'; known: w100"):
        datasets.load("nope")
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    assert all(reason for reason in datasets.available().values())
    with pytest.raises(datasets.DatasetUnavailable, match="pip install"):
        datasets.load("minnesota")
