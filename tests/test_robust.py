"""Robust estimation (issue 14): the core's stationarity rule, IRLS against cvxpy's Huber
optimum, GNC against GTSAM's GNC, the distributed robust scheme against IRLS, and the
estimates against the planted truth."""

from typing import ClassVar

import numpy as np
import pytest

import relest_opt as ro
from relest_opt import Outcome, Solver
from relest_opt.core.robust import (
    Loss,
    loss_options,
    noise_scale,
    robust_cost,
    robust_gradient,
    stationarity,
)
from relest_opt.graphs import index_from_spec

GRID = index_from_spec("grid:30:30")
TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10}


def rms_error(problem, x):
    """Root-mean-square error against the true states, in the common (mean-zero) gauge."""
    e = np.asarray(x) - problem.true_states
    return float(np.sqrt(np.mean((e - e.mean()) ** 2)))


@pytest.fixture(scope="module")
def grids():
    """30 x 30 grid: clean data, 5% and 20% gross outliers (same seed, same other noise)."""
    return {f: ro.Problem.simulate(GRID, seed=1, outliers=f) for f in (0.0, 0.05, 0.2)}


@pytest.fixture(scope="module")
def clean_error(grids):
    return rms_error(grids[0.0], ro.solve(grids[0.0], "sparse-direct").x)


def test_stationarity_is_the_least_squares_residual_for_l2():
    problem = ro.Problem.simulate(ro.topologies.ring(9), seed=3, anchors=[0])
    x = np.random.default_rng(0).normal(size=9)
    x[0] = problem.anchor_values[0]
    assert stationarity(problem, x, Loss("l2")) == pytest.approx(problem.relative_residual(x))


@pytest.mark.parametrize("name", ["huber", "cauchy", "tukey"])
def test_the_robust_gradient_is_the_derivative_of_the_robust_cost(name):
    problem = ro.Problem.simulate(ro.topologies.ring(7), seed=2, outliers=0.3)
    loss = Loss(name, 0.4)
    x = np.random.default_rng(1).normal(size=7)
    omega = loss.weight(problem.residuals(x))
    g = robust_gradient(problem, x, omega)
    h = 1e-6
    numeric = [
        (robust_cost(problem, x + h * e, loss) - robust_cost(problem, x - h * e, loss)) / (2 * h)
        for e in np.eye(7)
    ]
    np.testing.assert_allclose(g, numeric, rtol=1e-5, atol=1e-7)


def test_gtsam_m_estimators_are_the_same_losses():
    gtsam = pytest.importorskip("gtsam")
    r = np.array([-7.0, -1.2, 0.0, 0.3, 0.9, 1.6, 4.0])
    for name, cls in [
        ("huber", "Huber"),
        ("cauchy", "Cauchy"),
        ("tukey", "Tukey"),
        ("tls", "TruncatedLeastSquares"),
    ]:
        estimator = getattr(gtsam.noiseModel.mEstimator, cls).Create(1.5)
        ours = Loss(name, 1.5)
        np.testing.assert_allclose(ours.rho(r), [estimator.loss(v) for v in r], rtol=1e-12)
        np.testing.assert_allclose(ours.weight(r), [estimator.weight(v) for v in r], atol=1e-12)


def test_the_default_scale_estimates_the_noise_with_and_without_opposite_pairs():
    sigma = 0.05
    problem = ro.Problem.simulate(GRID, seed=4, noise=f"gaussian:{sigma}", outliers=0.2)
    assert noise_scale(problem) == pytest.approx(sigma, rel=0.3)  # pairs: states cancel
    one_way = ~np.isin(np.arange(problem.n_measurements), np.arange(problem.m, 2 * problem.m))
    single = ro.Problem.from_arrays(
        problem.src[one_way], problem.dst[one_way], problem.values[one_way], n=problem.n
    )
    assert noise_scale(single) == pytest.approx(sigma, rel=0.5)  # Huber fit's residual MAD


def test_irls_huber_is_cvxpy_huber_optimum(grids):
    pytest.importorskip("cvxpy")
    for fraction in (0.05, 0.2):
        problem = grids[fraction]
        irls = ro.solve(problem, "irls", loss="huber", tol=1e-10)
        scale = irls.options["scale"]
        reference = ro.solve(
            problem, "cvxpy-clarabel", loss="huber", scale=scale, solver_options=TIGHT
        )
        assert irls.converged and reference.converged, (irls.message, reference.message)
        loss = Loss("huber", scale)
        costs = robust_cost(problem, irls.x, loss), robust_cost(problem, reference.x, loss)
        assert costs[0] == pytest.approx(costs[1], rel=1e-12)
        if fraction == 0.05:  # a unique optimum: the states agree
            assert np.max(np.abs(irls.x - reference.x)) < 1e-6
            assert "not unique" not in irls.message
        else:  # nodes whose every residual exceeds c: a set of optima, and the core says so
            assert "possibly not unique" in irls.message


def test_robust_solvers_against_the_truth(grids, clean_error):
    """Least squares on the corrupted data is >= 3x worse than on the clean data; every
    robust solver is >= 3x better than that at 20% and within 1.5x of clean least squares
    at 5% (at 20% they reach 1.4-10x: docs/design.md, 'The 20% case')."""
    ls = rms_error(grids[0.2], ro.solve(grids[0.2], "sparse-direct").x)
    assert ls >= 3 * clean_error
    runs = [
        ("irls", {"loss": "huber"}),
        ("irls", {"loss": "cauchy"}),
        ("gnc", {"loss": "tls"}),
        ("gnc", {"loss": "tukey"}),
        ("robust-sigma-eta", {"loss": "huber"}),
    ]
    for name, opts in runs:
        for fraction, limit in ((0.05, 1.5 * clean_error), (0.2, ls / 3)):
            solution = ro.solve(grids[fraction], name, **opts)
            assert solution.converged, (name, opts, solution.message)
            assert rms_error(grids[fraction], solution.x) <= limit, (name, opts, fraction)


def test_gnc_tls_is_gtsam_gnc(grids):
    pytest.importorskip("gtsam")
    problem = grids[0.2]
    ours = ro.solve(problem, "gnc", loss="tls")
    theirs = ro.solve(problem, "gtsam-gnc", scale=ours.options["scale"])
    assert ours.converged and theirs.converged
    assert "local minimum of the non-convex TLS cost" in ours.message
    assert np.max(np.abs((ours.x - ours.x.mean()) - (theirs.x - theirs.x.mean()))) < 1e-6


def test_the_distributed_robust_scheme_reaches_centralized_irls(grids):
    problem = grids[0.05]
    central = ro.solve(problem, "irls", tol=1e-11)
    distributed = ro.solve(problem, "robust-sigma-eta", tol=1e-10)
    assert distributed.converged and distributed.info["reweightings"] > 1
    agreement = ro.agreement(problem, central, distributed, atol=1e-6)
    assert agreement.agree, agreement


def test_robust_runs_on_anchored_problems_keep_the_anchors():
    pytest.importorskip("cvxpy")
    grid = index_from_spec("grid:8:8")
    problem = ro.Problem.simulate(grid, seed=5, outliers=0.1, anchors=[0, 9])
    irls = ro.solve(problem, "irls", tol=1e-11)
    scale = irls.options["scale"]
    reference = ro.solve(problem, "cvxpy-clarabel", loss="huber", scale=scale, solver_options=TIGHT)
    assert irls.converged and irls.gauge == "anchored"
    np.testing.assert_allclose(irls.x[problem.anchor_index], problem.anchor_values)
    assert reference.converged and np.max(np.abs(irls.x - reference.x)) < 1e-6


def test_a_robust_claim_the_gradient_refutes_is_inaccurate_and_a_budget_is_honest():
    class Pretender(Solver):  # returns the least-squares estimate as its robust optimum
        name = "pretender"
        schema: ClassVar = {**loss_options("huber"), "tol": ro.kit.TOL_OPTION}

        def build(self, problem, options):
            return None

        def run(self, problem, model, options):
            x = ro.solve(problem, "sparse-direct").x
            return Outcome(x=x, claimed_converged=True, backend_status="ok")

    problem = ro.Problem.simulate(index_from_spec("grid:10:10"), seed=0, outliers=0.2)
    judged = ro.solve(problem, Pretender)
    assert judged.status is ro.Status.INACCURATE
    assert "huber cost's relative gradient" in judged.message
    short = ro.solve(problem, "irls", max_iter=2)
    assert short.status is ro.Status.NOT_CONVERGED


def test_robust_losses_are_refused_where_a_solver_has_none():
    problem = ro.Problem.simulate(ro.topologies.ring(6), seed=0)
    with pytest.raises(ro.InvalidOption):
        ro.solve(problem, "sparse-direct", loss="huber")
    with pytest.raises(ro.InvalidOption):
        ro.solve(problem, "cvxpy-clarabel", loss="tukey")  # not convex: no cvxpy model


def test_vector_states_are_solved_coordinate_by_coordinate():
    problem = ro.Problem.simulate(index_from_spec("grid:10:10"), seed=2, dim=2, outliers=0.1)
    solution = ro.solve(problem, "irls")
    assert solution.converged and solution.x.shape == (100, 2)
    assert len(solution.options["scale"]) == 2


@pytest.mark.parametrize(("loss", "chosen"), [("huber", "irls"), ("tls", "gnc"), ("cauchy", "gnc")])
def test_auto_takes_a_robust_loss_and_says_what_it_chose(loss, chosen):
    """auto routes a robust loss to the reweighting solver for it, and its answer is that
    solver's, judged by the robust cost's stationarity."""
    problem = ro.Problem.simulate(ro.graphs.grid(15, 15), seed=0, outliers=0.1)
    solution = ro.solve(problem, "auto", loss=loss)
    assert solution.converged and solution.info["chosen"] == chosen, solution.message
    direct = ro.solve(problem, chosen, loss=loss)
    np.testing.assert_array_equal(solution.x, direct.x)
    assert ro.solve(problem, "auto").info["chosen"] == "sparse-direct"  # l2: least squares


def test_cycle_tls_reaches_clean_least_squares_at_20_percent_where_gnc_does_not():
    """Issue 32: the report's 20% grid case (both directions measured, each independently a
    gross error U(-10, 10) against U(-0.1, 0.1) noise), seeds 0 and 1: over the nodes the
    measurements identify (the planted outliers decide: ``identifiable``; seed 0 has two
    nodes whose three good measurements out tie with three gross errors that agree by chance),
    cycle-tls within 1.5x of least squares on the clean data of the same seed and nodes,
    GNC-TLS beyond 3x on the same problems, and cycle-tls's rejected measurements the planted
    outliers (precision and recall >= 0.95, against the planted mask)."""
    from relest_opt.bench.measures.robust import identifiable

    for seed in (0, 1):
        clean = ro.Problem.simulate(GRID, seed=seed)
        problem = ro.Problem.simulate(GRID, seed=seed, outliers=0.2)
        ours = ro.solve(problem, "cycle-tls")
        known = identifiable(problem, ours.options["scale"])
        assert known.sum() >= 890, seed

        def error(p, x, known=known):
            e = np.asarray(x)[known] - p.true_states[known]
            return float(np.sqrt(np.mean((e - e.mean()) ** 2)))

        reference = error(clean, ro.solve(clean, "sparse-direct").x)
        gnc = ro.solve(problem, "gnc", loss="tls", scale=ours.options["scale"])
        assert ours.converged, ours.message
        assert "not certified" in ours.info["global"]
        assert error(problem, ours.x) <= 1.5 * reference, seed
        assert error(problem, gnc.x) >= 3 * reference, seed  # the case is not easy
        rejected = np.abs(problem.residuals(ours.x)) > ours.options["scale"]
        planted = problem.outlier_mask
        assert rejected[planted].mean() >= 0.95 and planted[rejected].mean() >= 0.95


def test_cycle_scores_separate_the_planted_outliers_at_30_percent():
    """CEMP over the grid's 4-cycles (30% gross errors: the pairs that agree, 49% of the
    edges, do not percolate): the seeds are >= 98% good measurements and hold >= 80% of the
    good ones, against the planted mask."""
    from relest_opt.solvers.cycles import cycle_seeds

    problem = ro.Problem.simulate(GRID, seed=0, outliers=0.3)
    seeds = cycle_seeds(problem, noise_scale(problem))
    planted = problem.outlier_mask
    assert (~planted[seeds]).mean() >= 0.98
    assert seeds[~planted].mean() >= 0.8


def test_the_noise_scale_holds_when_most_pairs_carry_a_gross_error():
    """At 40% and 50% gross errors, 64-75% of the opposite pairs are hit: the lowest fixed
    point of the trimmed MAD still finds the noise (U(-0.1, 0.1): sd 0.0577)."""
    for fraction in (0.4, 0.5):
        problem = ro.Problem.simulate(GRID, seed=0, outliers=fraction)
        assert noise_scale(problem) == pytest.approx(0.1 / np.sqrt(3), rel=0.2)


def test_cycle_tls_without_opposite_pairs_starts_from_gnc():
    problem = ro.Problem.simulate(index_from_spec("grid:10:10"), seed=3, outliers=0.05)
    one_way = problem.src < problem.dst
    single = ro.Problem.from_arrays(
        problem.src[one_way], problem.dst[one_way], problem.values[one_way], n=problem.n
    )
    ours = ro.solve(single, "cycle-tls")
    assert ours.converged and ours.info["seeds"] == 0 and ours.info["start"].startswith("gnc")
