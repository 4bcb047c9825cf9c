"""Hot paths timed with pytest-benchmark: ``pytest benchmarks/`` (``--benchmark-only``).

Speed is judged by ratios within one run, never by a clock in the test suite: compare the
groups' rows side by side (``distributed-step`` times a Sigma_0 step next to a bare scipy
CSR mat-vec of the same matrix; ``laplacian-solvers`` the suite's solvers next to direct
package calls; ``uncertainty`` exact variances next to GTSAM's ``Marginals`` of the same
problem). ``relest-opt speed`` makes the 10^6-node versions of these comparisons.
"""

import numpy as np
import pytest

import relest_opt as ro
from relest_opt.graphs import index_from_spec

SPECS = ["grid:316:316", "expander:100000:4:seed=0"]
FAST_SOLVERS = ["auto", "apxchol-pcg", "approx-chol-cg", "amg-cg", "cg", "sparse-direct"]


@pytest.fixture(scope="module", params=SPECS)
def problem(request):
    prob = ro.Problem.simulate(index_from_spec(request.param), seed=0)
    for view in ("normal", "quadratic", "distributed", "least_squares"):
        getattr(prob, view)  # views are built once, outside the timings
    prob.origin["spec"] = request.param
    return prob


@pytest.mark.benchmark(group="problem-build")
@pytest.mark.parametrize("spec", ["grid:1000:1000", "expander:1000000:4:seed=0"])
def test_problem_and_views_1e6(benchmark, spec):
    index = index_from_spec(spec)

    def build():
        prob = ro.Problem.simulate(index, seed=0)
        return prob.normal, prob.quadratic, prob.distributed, prob.least_squares

    benchmark.pedantic(build, rounds=3)


@pytest.fixture(scope="module")
def arrays_1e6_edges():
    """Index arrays of 10^6 edges (an expander on 5 x 10^5 nodes), both directions measured."""
    index = index_from_spec("expander:500000:4:seed=0")
    prob = ro.Problem.simulate(index, seed=0)
    return np.asarray(prob.src), np.asarray(prob.dst), np.asarray(prob.values)


@pytest.mark.benchmark(group="from-arrays-vs-solve")
def test_from_arrays_1e6_edges(benchmark, arrays_1e6_edges):
    prob = benchmark.pedantic(ro.Problem.from_arrays, args=arrays_1e6_edges, rounds=3)
    assert prob.m == 10**6


@pytest.mark.benchmark(group="from-arrays-vs-solve")
def test_fastest_solve_on_the_same_1e6_edges(benchmark, arrays_1e6_edges):
    prob = ro.Problem.from_arrays(*arrays_1e6_edges)
    assert prob.normal.L.shape  # the view is built once, outside the timing
    sol = benchmark.pedantic(ro.solve, args=(prob, "cg"), rounds=3)  # fastest on expanders
    assert sol.converged


@pytest.mark.benchmark(group="spectral")
def test_spectral_summary(benchmark):
    graph = ro.graphs.ring(10**5)
    summary = benchmark.pedantic(ro.spectral_summary, args=(graph,), rounds=3)
    assert summary.lambda_1 > 0


@pytest.mark.benchmark(group="laplacian-solvers")
@pytest.mark.parametrize("name", FAST_SOLVERS)
def test_solver(benchmark, problem, name):
    if name == "sparse-direct" and problem.origin["spec"].startswith("expander"):
        pytest.skip("sparse-direct needs minutes on a 10^5-node expander (fill-in)")
    sol = benchmark.pedantic(ro.solve, args=(problem, name), rounds=3)
    assert sol.converged


@pytest.mark.benchmark(group="laplacian-solvers")
def test_apxchol_direct_call(benchmark, problem):
    import apxchol

    b = 0.5 * problem.normal.xt
    result = benchmark.pedantic(apxchol.solve, args=(problem.normal.L, b - b.mean()), rounds=3)
    assert result.converged


@pytest.mark.benchmark(group="distributed-step")
@pytest.mark.parametrize("scheme", ["sigma0", "sigma-eta"])
def test_100_steps(benchmark, problem, scheme):
    extra = {"eta": 0.3} if scheme == "sigma-eta" else {}
    sol = benchmark(ro.solve, problem, scheme, max_iter=100, tol=1e-300, **extra)
    assert sol.iterations == 100


@pytest.mark.benchmark(group="distributed-step")
def test_100_bare_csr_matvecs(benchmark, problem):
    F = problem.distributed.F0
    x = np.random.default_rng(0).normal(size=problem.n)

    def bare():
        y = x
        for _ in range(100):
            y = F @ y
        return y

    benchmark(bare)


@pytest.mark.benchmark(group="accelerated-set-up")
@pytest.mark.parametrize("part", ["spectral_bounds", "heavy-ball iterations"])
def test_accelerated_set_up_against_its_iterations(benchmark, problem, part):
    """Issue 17: the set-up (Lanczos bounds) should cost at most the iterations it designs."""
    if part == "spectral_bounds":

        def run():
            problem.forget_derived()
            return ro.spectral_bounds(problem)

    else:
        ro.spectral_bounds(problem)

        def run():
            return ro.solve(problem, "heavy-ball")

    benchmark.pedantic(run, rounds=3)


@pytest.mark.benchmark(group="normal-view-vs-scipy")
@pytest.mark.parametrize("how", ["relest-opt", "plain scipy"])
def test_normal_view_build_against_plain_scipy(benchmark, arrays_1e6_edges, how):
    """Issue 17: from index arrays to L and x~, against one COO-to-CSR build of the same L
    (int32 indices, duplicates summed) and two bincounts. relest-opt's side also checks the
    input and the graph's connectivity. Measured 0.75-1.14x at 10^6 nodes."""
    import scipy.sparse as sp

    src, dst, values = arrays_1e6_edges
    n = int(max(src.max(), dst.max())) + 1

    def relest():
        return ro.Problem.from_arrays(src, dst, values).normal

    def plain():
        s32, d32 = src.astype(np.int32), dst.astype(np.int32)
        rows, cols = np.concatenate([s32, d32, s32, d32]), np.concatenate([d32, s32, s32, d32])
        ones = np.ones(src.size)
        data = 0.5 * np.concatenate([-ones, -ones, ones, ones])
        L = sp.csr_array(sp.coo_array((data, (rows, cols)), shape=(n, n)))
        return L, np.bincount(dst, values, n) - np.bincount(src, values, n)

    benchmark.pedantic(relest if how == "relest-opt" else plain, rounds=3)


@pytest.fixture(scope="module")
def grid_100():
    from relest_opt.bench.measures.quality import unit_problem

    return unit_problem(ro.Problem.simulate(index_from_spec("grid:100:100"), seed=0))


@pytest.mark.benchmark(group="uncertainty")
def test_exact_variances(benchmark, grid_100):
    benchmark(ro.uncertainty, grid_100, anchors=[0])


@pytest.mark.benchmark(group="uncertainty")
def test_gtsam_marginals_of_the_same_problem(benchmark, grid_100):
    pytest.importorskip("gtsam")
    from relest_opt.bench.measures.quality import gtsam_marginals

    benchmark.pedantic(gtsam_marginals, args=(grid_100,), rounds=3, iterations=1)


@pytest.fixture(scope="module")
def approx_chol_run(problem):
    """approx-chol-cg's build and answer on the problem, and its preconditioner."""
    impl = ro.get_solver("approx-chol-cg")()
    options = impl.option_schema().merge({}, problem)
    model = impl.build(problem, options)
    return impl, options, model, impl.run(problem, model, options)


@pytest.mark.benchmark(group="certificate")
def test_solver_run_beside_its_certificate(benchmark, problem, approx_chol_run):
    impl, options, model, _ = approx_chol_run
    benchmark.pedantic(impl.run, args=(problem, model, options), rounds=3)


@pytest.mark.benchmark(group="certificate")
@pytest.mark.parametrize("fresh", [True, False])
def test_certificate_of_that_answer(benchmark, problem, approx_chol_run, fresh):
    """The core's error bound of approx-chol-cg's answer, beside its run: on a fresh problem
    (the spanning tree built) and on one that keeps it."""
    from relest_opt.core.certify import error_bound

    _, _, _, outcome = approx_chol_run

    def setup():
        target = problem
        if fresh:
            target = ro.Problem.from_arrays(
                problem.src, problem.dst, problem.values, problem.weights, n=problem.n
            )
            assert target.normal.L.shape  # the view is the solver's, built before the check
        return (target,), {}

    def bound(target):
        return error_bound(
            target, outcome.x, preconditioner=outcome.preconditioner, iterations=outcome.iterations
        )

    found = benchmark.pedantic(bound, setup=setup, rounds=3)
    assert found.value is not None and found.value <= 1e-2
