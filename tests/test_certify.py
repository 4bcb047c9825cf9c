"""The a-posteriori error bound: `converged` is certified, not just a small residual.

References are independent of the core: numpy's ``lstsq`` on the weighted incidence system
(its error grows with ``sqrt(cond L)``, not ``cond L``) and, on a path, exact rational sums.
"""

import warnings
from fractions import Fraction

import networkx as nx
import numpy as np
import pytest
from references import lstsq as _lstsq

import relest_opt as ro
from relest_opt.core.certify import ERROR_BOUND_LIMIT, CheckKey

SOLVERS = ["cg", "amg-cg", "approx-chol-cg", "apxchol-pcg", "clarabel", "cvxpy-clarabel"]
SOLVERS += ["casadi-ipopt", "casadi-qpoases", "sparse-direct", "auto", "lsqr", "pinv"]


def _grid(low, high, seed=0):
    graph = nx.grid_2d_graph(10, 10)
    rng = np.random.default_rng(seed)
    weights = {e: float(10 ** rng.uniform(np.log10(low), np.log10(high))) for e in graph.edges}
    values = {e: float(rng.normal()) for e in graph.edges}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ro.PrecisionWarning)
        return ro.Problem.from_measurements(graph, values, weights)


def _relative_d_error(problem, x, reference):
    """``||D^1/2 (x - x*)|| / ||D^1/2 x*||``, constants removed in the D inner product: the
    norm the certificate bounds."""
    d = problem.normal.L.diagonal()
    d = d / d.max()

    def norm(v):
        v = v - (d @ v) / d.sum()
        return float(np.sqrt(d @ v**2))

    return norm(x - reference) / norm(reference)


def _available(names):
    return [name for name in names if ro.registry()[name].available]


@pytest.mark.parametrize("name", _available(SOLVERS))
def test_weights_beyond_double_precision_are_never_converged(name):
    # issue 12: with weights over 1e-12..1e12 on a 10 x 10 grid, 8 of 22 solvers said
    # `converged` 50% to 3000x off; every float64 answer is wrong there (80-digit reference)
    problem = _grid(1e-12, 1e12)
    solution = ro.solve(problem, name)
    assert not solution.converged, (name, solution.residual, solution.error_bound)


def test_a_weight_spread_beyond_float64_warns_at_construction():
    graph = nx.path_graph(3)
    with pytest.warns(ro.PrecisionWarning, match="spread from 1.0e-09 to 1.0e"):
        ro.Problem.from_measurements(graph, {(0, 1): 1.0, (1, 2): 2.0}, {(0, 1): 1e-9, (1, 2): 1e9})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ro.Problem.from_measurements(graph, {(0, 1): 1.0, (1, 2): 2.0}, {(0, 1): 1e-6, (1, 2): 1e6})


def test_beyond_precision_is_said_with_the_spread():
    solution = ro.solve(_grid(1e-12, 1e12), "cg")
    assert solution.status is ro.Status.INACCURATE
    assert "beyond double precision" in solution.message
    assert "spread" in solution.message


@pytest.mark.parametrize("name", _available(SOLVERS))
def test_converged_is_within_the_certified_error_and_the_bound_holds(name):
    # at 1e-6..1e6, cg stopped at residual 6e-9 while 7% off, clarabel 2%, lsqr 1.5%: all
    # were `converged`
    problem = _grid(1e-6, 1e6)
    reference = _lstsq(problem)
    solution = ro.solve(problem, name)
    error = _relative_d_error(problem, solution.x, reference)
    if solution.converged:
        assert error <= ERROR_BOUND_LIMIT
    if solution.error_bound is not None:
        assert error <= 1.01 * solution.error_bound + 1e-12, (error, solution.error_bound)


def test_an_ill_conditioned_run_says_how_far_off_it_can_be():
    solution = ro.solve(_grid(1e-6, 1e6), "cg")
    assert solution.status is ro.Status.INACCURATE
    assert "condition number" in solution.message and "smaller tol" in solution.message
    assert solution.error_bound > ERROR_BOUND_LIMIT
    tight = ro.solve(_grid(1e-6, 1e6), "sparse-direct")
    assert tight.converged and tight.error_bound <= ERROR_BOUND_LIMIT


def test_a_path_is_checked_against_exact_sums():
    # a tree: the estimate is the running sum of the measurements, whatever the weights
    n = 400
    rng = np.random.default_rng(3)
    values = rng.normal(size=n - 1) * 5
    weights = rng.uniform(1.0, 20.0, n - 1)
    problem = ro.Problem.from_arrays(np.arange(n - 1), np.arange(1, n), values, weights, n=n)
    sums = [Fraction(0)]
    for value in values:
        sums.append(sums[-1] + Fraction(value))
    mean = sum(sums) / n
    exact = np.array([float(s - mean) for s in sums])
    for name in ("cg", "sparse-direct", "clarabel", "sigma-eta"):
        solution = ro.solve(problem, name)
        error = _relative_d_error(problem, solution.x, exact)
        assert not solution.converged or error <= ERROR_BOUND_LIMIT, (name, error)
        assert solution.error_bound is None or error <= 1.01 * solution.error_bound + 1e-12


def test_the_bound_is_cheap_where_chung_suffices_and_kept_across_forget():
    problem = ro.Problem.simulate(ro.graphs.ring(50), seed=1)
    bound = ro.error_bound(problem, ro.solve(problem, "sparse-direct").x)
    assert bound.source == "Chung's bound" and bound.value < 1e-10
    problem.forget_derived()
    assert problem.known(CheckKey.CHUNG) is not None


@pytest.mark.parametrize(
    ("solver", "spec"),
    [
        ("approx-chol-cg", "grid:60:60"),
        ("approx-chol-cg", "wgrid:60:60:spread=10000.0:seed=1"),
        ("approx-chol-cg", "delaunay:4000:seed=2"),
        ("amg-cg", "delaunay:4000:seed=2"),
    ],
)
def test_the_preconditioned_l1_floor_is_below_the_exact_l1_and_gives_the_same_verdict(spec, solver):
    from relest_opt.core.spectral import preconditioned_lambda_1
    from relest_opt.graphs import index_from_spec

    index = index_from_spec(spec)
    solution = ro.solve(ro.Problem.simulate(index, seed=0), solver)  # certified with it
    problem = ro.Problem.simulate(index, seed=0)
    impl = ro.get_solver(solver)()
    model = impl.build(problem, impl.option_schema().merge({}, problem))
    found = preconditioned_lambda_1(problem, impl.inverse(model))
    plain = ro.Problem.simulate(index, seed=0)  # the same x judged through the spectrum
    bound = ro.error_bound(plain, solution.x)
    assert solution.status == ("converged" if bound.value <= ERROR_BOUND_LIMIT else "inaccurate")
    floor, steps = found
    exact = ro.spectral_summary(problem).lambda_1
    assert 0.3 * exact <= floor <= exact and steps < 100
    assert bound.value <= solution.error_bound <= 3.5 * bound.value  # the floor's margin


@pytest.mark.parametrize(
    "spec",
    ["ring:1500", "complete:60", "wgrid:30:40:spread=10000.0:seed=3", "expander:1200:4:seed=1"],
)
@pytest.mark.parametrize("exact", [True, False])
def test_the_one_vector_lobpcg_floor_is_within_half_of_the_dense_l1(spec, exact):
    """The floor against numpy's dense spectrum of ``Lsym``: with an exact inverse (its
    search space stops growing within a few steps: the eigenvector is found) and with the
    inverse of a Laplacian whose weights are off by up to 2x (spectrally equivalent, as a
    fast solver's preconditioner is); the complete graph's nonzero eigenvalues all equal."""
    from relest_opt.core.spectral import preconditioned_lambda_1
    from relest_opt.graphs import index_from_spec

    problem = ro.Problem.simulate(index_from_spec(spec), seed=0)
    L = problem.normal.L.toarray()
    root = np.sqrt(np.diag(L))
    dense = np.linalg.eigvalsh(L / root[:, None] / root[None, :])[1]
    if not exact:
        skew = np.exp(np.random.default_rng(1).uniform(-0.7, 0.7, L.shape))
        A = -np.triu(L, 1) * np.triu(skew, 1)
        A = A + A.T
        L = np.diag(A.sum(axis=1)) - A
    pinv = np.linalg.pinv(L)
    floor, steps = preconditioned_lambda_1(problem, lambda v: pinv @ v)
    assert 0.375 * dense <= floor <= dense  # (theta - r) / 2 with r <= theta / 4
    assert steps <= (20 if exact else 60)


def test_the_core_times_its_check_apart_from_the_solver():
    """``info["check_time"]``: the core's verdict, outside build and solve time (with auto's
    continuation, whose extra iterations are solve time), and summed over coordinates."""
    import time

    from relest_opt.graphs import index_from_spec

    index = index_from_spec("wgrid:40:40:spread=10000.0:seed=0")
    for dim in (1, 2):
        problem = ro.Problem.simulate(index, seed=0, dim=dim)
        start = time.perf_counter()
        solution = ro.solve(problem, "auto", tol=1e-8)
        wall = time.perf_counter() - start
        check = solution.info["check_time"]
        assert check > 0.0 and solution.build_time + solution.solve_time + check <= wall


@pytest.mark.parametrize(
    "spec",
    ["aniso:50:50:ratio=1000.0", "wgrid:50:50:spread=1000000.0:seed=1", "rgg:3000:8:seed=0",
     "chimera:3000:seed=0", "ribbon:10:300", "ba:3000:2:seed=0"],
)  # fmt: skip
def test_the_floor_stays_below_l1_whatever_the_start(spec):
    """From three random starts, with approx-chol's factor (the solver `auto` hands over on
    these families), the floor lies in [0.3, 1] x the spectral summary's ``l_1`` (at 10^4
    nodes, 11 families x 2 preconditioners x 5 starts: 0.376-0.500)."""
    from relest_opt.core.spectral import preconditioned_lambda_1
    from relest_opt.graphs import index_from_spec

    problem = ro.Problem.simulate(index_from_spec(spec), seed=0)
    exact = ro.spectral_summary(problem).lambda_1
    impl = ro.get_solver("approx-chol-cg")()
    inverse = impl.inverse(impl.build(problem, impl.option_schema().merge({}, problem)))
    for seed in range(3):
        floor, _ = preconditioned_lambda_1(problem, inverse, seed=seed)
        assert 0.3 * exact <= floor <= exact
