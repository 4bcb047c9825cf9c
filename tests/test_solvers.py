"""The built-in solvers against independent references, and the core's honesty checks."""

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import relest_opt as ro
from relest_opt import Outcome, Solver


def test_pinv_sparse_direct_and_lstsq_agree(er_problem):
    pinv = ro.solve(er_problem, "pinv")
    direct = ro.solve(er_problem, "sparse-direct")
    lstsq = np.linalg.lstsq(
        er_problem.least_squares.C.toarray(), -er_problem.least_squares.y, rcond=None
    )[0]
    np.testing.assert_allclose(pinv.x, direct.x, atol=1e-12)
    np.testing.assert_allclose(pinv.x, lstsq, atol=1e-12)
    assert pinv.converged and direct.converged
    assert pinv.residual < 1e-12 and direct.residual < 1e-12


def test_distributed_schemes_keep_the_degree_weighted_sum(er_problem):
    d = er_problem.distributed.degrees
    x0 = np.random.default_rng(0).normal(size=er_problem.n)
    for name in ("sigma0", "sigma-eta"):
        sol = ro.solve(er_problem, name, x0=x0, max_iter=60, record_states=True)
        sums = sol.trace.states @ d
        np.testing.assert_allclose(sums, d @ x0, rtol=1e-12, atol=1e-12)
        assert sol.trace.states.shape == (sol.iterations + 1, er_problem.n)


def test_distributed_limit_is_shifted_by_the_degree_weighted_mean(er_problem):
    x_star = ro.solve(er_problem, "pinv").x
    expected = (
        x_star - (er_problem.distributed.degrees @ x_star) / er_problem.distributed.degrees.sum()
    )
    for name in ("sigma0", "sigma-eta"):
        sol = ro.solve(er_problem, name, tol=1e-12)
        assert sol.converged
        np.testing.assert_allclose(sol.x, expected, atol=1e-9)
        np.testing.assert_allclose(sol.x, er_problem.distributed.limit(x_star), atol=1e-9)
        assert abs(sol.x.mean() - x_star.mean()) > 1e-3  # a real offset on this graph


def test_sigma0_on_a_bipartite_graph_is_reported_not_converged():
    prob = ro.Problem.simulate(ro.graphs.paper_bipartite5(), seed=0)
    sol = ro.solve(prob, "sigma0", max_iter=500)
    assert sol.status is ro.Status.NOT_CONVERGED and not sol.converged
    assert sol.iterations == 500
    assert "bipartite" in sol.message
    eta = ro.solve(prob, "sigma-eta")
    assert eta.converged and eta.info["eta"] == pytest.approx(ro.spectral_summary(prob).eta_star)


def test_complete_graph_converges_in_one_step_with_eta_star():
    prob = ro.Problem.simulate(ro.graphs.complete(36), seed=2)
    sol = ro.solve(prob, "sigma-eta", eta="optimal", tol=1e-12)
    assert sol.converged and sol.iterations == 1
    assert sol.info["eta"] == pytest.approx(1 / 36)


def test_measured_rate_matches_the_predicted_rate():
    prob = ro.Problem.simulate(ro.graphs.circulant(36, [1, 2]), seed=0)
    x_star = ro.solve(prob, "pinv").x
    limit = prob.distributed.limit(x_star)
    sol = ro.solve(prob, "sigma-eta", eta=0.3, max_iter=200, record_states=True, tol=1e-300)
    errors = np.linalg.norm(sol.trace.states - limit, axis=1)
    measured = (errors[150] / errors[100]) ** (1 / 50)
    assert measured == pytest.approx(ro.spectral_summary(prob).rate(0.3), rel=1e-3)


def test_trace_records_cost_and_residual(er_problem):
    sol = ro.solve(er_problem, "sigma0", max_iter=30, tol=1e-300)
    assert sol.status is ro.Status.NOT_CONVERGED
    assert len(sol.trace.cost) == len(sol.trace.residual) == 31
    assert sol.trace.states is None
    assert sol.trace.residual[-1] == pytest.approx(sol.residual, rel=1e-9)
    assert sol.trace.cost[-1] == pytest.approx(er_problem.cost(sol.x), rel=1e-12)
    assert sol.trace.cost[0] == pytest.approx(er_problem.cost(np.zeros(er_problem.n)))
    assert np.all(np.diff(sol.trace.cost[5:]) <= 1e-12)  # the cost settles monotonically


def test_timings_and_backend_fields_are_filled(er_problem):
    for name in ro.available_solvers():
        budget = {"max_iter": 10**4} if name == "gossip-edge" else {}  # ergodic: slow by nature
        sol = ro.solve(er_problem, name, **budget)
        assert sol.build_time >= 0 and sol.solve_time > 0
        assert sol.backend and sol.backend_version != "unknown"
        assert sol.gauge in ("min-norm", "degree-weighted", "free")


class Liar(Solver):
    """Claims convergence for an all-zeros answer."""

    name = "liar"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        return Outcome(x=np.zeros(problem.n), claimed_converged=True, backend_status="optimal")


class NaNSolver(Liar):
    name = "nan"

    def run(self, problem, model, options):
        return Outcome(x=np.full(problem.n, np.nan), claimed_converged=True, backend_status="ok")


class Crasher(Liar):
    name = "crasher"

    def run(self, problem, model, options):
        raise RuntimeError("backend segment exploded")


class WrongShape(Liar):
    name = "wrong-shape"

    def run(self, problem, model, options):
        return Outcome(x=np.zeros(3), claimed_converged=True, backend_status="ok")


def test_the_core_does_not_take_a_solvers_word(er_problem):
    sol = ro.solve(er_problem, Liar)
    assert sol.status is ro.Status.INACCURATE and not sol.converged
    assert "residual" in sol.message
    assert ro.solve(er_problem, NaNSolver).status is ro.Status.DIVERGED
    with pytest.raises(ro.SolverFailed, match="RuntimeError: backend segment exploded"):
        ro.solve(er_problem, Crasher)
    with pytest.raises(ro.SolverFailed, match="shape"):
        ro.solve(er_problem, WrongShape())


def test_amg_threads_on_one_problem_give_the_sequential_answer(monkeypatch):
    """pyamg draws from numpy's global generator; the solver seeds it for repeatable runs.
    Threads solving one problem at once must not reseed it under each other: every thread's
    estimate is the sequential one, bit for bit (numpy's draws slowed to force the overlap)."""
    pytest.importorskip("pyamg")
    problem = ro.Problem.simulate(ro.graphs.grid(12, 12), seed=0)
    expected = ro.solve(problem, "amg-cg").x
    draw = np.random.rand

    def slow(*shape):
        time.sleep(0.002)
        return draw(*shape)

    monkeypatch.setattr(np.random, "rand", slow)
    with ThreadPoolExecutor(4) as pool:
        estimates = list(pool.map(lambda _: ro.solve(problem, "amg-cg").x, range(8)))
    for x in estimates:
        np.testing.assert_array_equal(x, expected)
