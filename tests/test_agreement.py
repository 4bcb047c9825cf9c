"""Gauge-aware agreement (docs/design.md, "The gauge")."""

import numpy as np
import pytest

import relest_opt as ro


def test_a_constant_shift_agrees_and_is_reported(er_problem):
    x = ro.solve(er_problem, "pinv").x
    check = ro.agreement(er_problem, x, x + 2.5)
    assert check.agree
    assert check.gauge_offset == pytest.approx(-2.5)
    assert check.max_abs_diff < 1e-12
    assert check.cost_gap == pytest.approx(0.0, abs=1e-10)
    assert "different gauges" in check.explanation


def test_a_real_difference_disagrees(er_problem):
    x = ro.solve(er_problem, "pinv").x
    y = x.copy()
    y[0] += 1e-3
    check = ro.agreement(er_problem, x, y)
    assert not check.agree
    assert check.max_abs_diff == pytest.approx(1e-3 * (1 - 1 / er_problem.n), rel=1e-6)
    assert check.cost_gap > 0


def test_the_distributed_offset_is_explained_and_predicted(er_problem):
    ref = ro.solve(er_problem, "pinv")
    dist = ro.solve(er_problem, "sigma-eta")
    check = ro.agreement(er_problem, ref, dist)
    d = er_problem.distributed.degrees
    assert check.agree
    assert check.gauge_offset == pytest.approx((d @ ref.x) / d.sum(), abs=1e-9)
    assert check.predicted_offset == pytest.approx(check.gauge_offset, abs=1e-9)
    assert "distributed" in check.explanation


def test_regular_graphs_have_no_offset():
    prob = ro.Problem.simulate(ro.graphs.circulant(20, [1, 3]), seed=0)
    check = ro.agreement(prob, ro.solve(prob, "pinv"), ro.solve(prob, "sigma-eta"))
    assert check.agree and abs(check.gauge_offset) < 1e-9
    assert check.explanation.startswith("same gauge")


def test_a_raw_comparison_would_report_a_false_disagreement(er_problem):
    ref, dist = ro.solve(er_problem, "pinv"), ro.solve(er_problem, "sigma0")
    assert np.max(np.abs(ref.x - dist.x)) > 1e-3  # raw difference: the offset
    assert ro.agreement(er_problem, ref, dist).agree  # common gauge: the same estimate
