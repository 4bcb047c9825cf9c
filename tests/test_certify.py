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


def _relative_error(problem, x, reference):
    """``max_i |e_i - mean e| / max_i |x*_i - mean x*|``: ``ro.agreement``'s norm, the one the
    certificate bounds (no mean removed from ``e`` on an anchored problem)."""
    e = x - reference
    if not problem.anchored:
        e = e - e.mean()
    return float(np.max(np.abs(e)) / np.max(np.abs(reference - reference.mean())))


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
    error = _relative_error(problem, solution.x, reference)
    if solution.converged:
        assert error <= ERROR_BOUND_LIMIT
    if solution.error_bound is not None:
        assert error <= 1.01 * solution.error_bound + 1e-12, (error, solution.error_bound)


def test_an_ill_conditioned_run_says_how_far_off_it_can_be():
    solution = ro.solve(_grid(1e-6, 1e6), "cg")
    assert solution.status is ro.Status.INACCURATE
    assert "can be off by" in solution.message and "smaller tol" in solution.message
    assert solution.error_bound > ERROR_BOUND_LIMIT
    tight = ro.solve(_grid(1e-6, 1e6), "sparse-direct")
    assert tight.converged and tight.error_bound <= ERROR_BOUND_LIMIT


def test_a_light_pendant_is_not_hidden():
    # issue 29: a tree, so x* fits both measurements exactly (x2 - x0 = 10); five solvers met
    # their residual 50-100% off in the light node, and all were `converged`
    problem = ro.Problem.from_arrays([0, 0], [1, 2], [1.0, 10.0], [1.0, 1e-10])
    exact = np.array([-11.0, -8.0, 19.0]) / 3.0
    for name in _available([*SOLVERS, "cvxpy-osqp", "gtsam-lm", "sigma-eta"]):
        solution = ro.solve(problem, name, **ro.get_solver(name).tight_options)
        error = _relative_error(problem, solution.x, exact)
        if solution.converged:
            assert error <= solution.error_bound <= ERROR_BOUND_LIMIT, (name, error)
        elif error > ERROR_BOUND_LIMIT:
            assert solution.status is ro.Status.INACCURATE, name
        assert solution.error_bound is not None, name
    assert ro.solve(problem, "sparse-direct").converged
    assert not ro.solve(problem, "cg", **ro.get_solver("cg").tight_options).converged


def test_a_path_is_checked_against_exact_sums():
    # a tree: the estimate is the running sum of the measurements, whatever the weights
    n = 150  # sigma-eta needs ~n^2 steps on a path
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
        error = _relative_error(problem, solution.x, exact)
        assert not solution.converged or error <= ERROR_BOUND_LIMIT, (name, error)
        assert solution.error_bound is None or error <= 1.01 * solution.error_bound + 1e-12


def test_the_tree_and_factor_are_kept_across_forget():
    problem = ro.Problem.simulate(ro.graphs.ring(50), seed=1)
    bound = ro.error_bound(problem, ro.solve(problem, "sparse-direct").x)
    assert bound.value < 1e-10 and bound.estimate <= bound.value
    problem.forget_derived()
    assert problem.known(CheckKey.TREE) is not None


@pytest.mark.parametrize(
    ("solver", "spec"),
    [
        ("approx-chol-cg", "grid:60:60"),
        ("approx-chol-cg", "wgrid:60:60:spread=10000.0:seed=1"),
        ("amg-cg", "delaunay:4000:seed=2"),
        ("cg", "expander:3000:4:seed=1"),
        ("approx-chol-cg", "aniso:40:40:ratio=1000.0"),
    ],
)
@pytest.mark.parametrize("tol", [1e-6, 1e-10])
def test_the_bound_is_sound_and_sharp(spec, solver, tol):
    """Against a 1e-14 solve: never below the true error in agreement's norm, and within the
    100x the certificate promises on these families (``docs/design.md``, "Error bound")."""
    from relest_opt.graphs import index_from_spec

    problem = ro.Problem.simulate(index_from_spec(spec), seed=0)
    reference = ro.solve(problem, "sparse-direct").x
    x = ro.solve(problem, solver, tol=tol).x
    error = _relative_error(problem, x, reference)
    bound = ro.error_bound(problem, x)
    assert error <= bound.value
    if error > 1e-13:
        assert bound.value <= 100 * error, (bound, error)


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
    "spec", ["grid:12:17", "wgrid:10:10:spread=10000.0:seed=2", "ba:400:2:seed=1", "ring:60"]
)
def test_the_tree_bounds_energy_and_resistance_against_the_pseudo_inverse(spec):
    """Thomson's principle and Rayleigh's monotonicity, checked against numpy's dense
    pseudo-inverse: the tree flow's energy is at least ``q^T L^+ q`` (and equals it on a tree
    itself), the tree path's resistance at least the effective one, the gauge resistance at
    least ``L^+``'s diagonal; shallow trees summed level by level give the prefix sums'
    subtree sums; a forest rooted at anchors bounds ``q_F^T L_FF^-1 q_F``."""
    from relest_opt.core import tree as module
    from relest_opt.graphs import index_from_spec

    problem = ro.Problem.simulate(index_from_spec(spec), seed=0)
    L = problem.normal.L
    n = L.shape[0]
    dense = L.toarray()
    pinv = np.linalg.pinv(dense)
    rng = np.random.default_rng(0)
    for anchors in (None, np.array([0, n // 2])):
        tree = module.spanning_tree(problem.adjacency, anchors)
        q = rng.standard_normal(n)
        if anchors is None:
            q -= q.mean()
            exact = q @ pinv @ q
            root = tree.order[0]
            reff = np.diag(pinv) + pinv[root, root] - 2 * pinv[:, root]
            assert np.all(tree.resistance >= reff * (1 - 1e-9))
            # each node to the mean: above L^+'s diagonal, at most 2 R_max, and the largest
            # energy of the tree flows routing e_i - 1/n, taken one node at a time
            gauge = tree.gauge_resistance()
            flows = max(tree.flow_norm(np.eye(n)[i] - 1.0 / n) ** 2 for i in range(n))
            assert np.diag(pinv).max() <= gauge <= 2 * tree.resistance.max()
            assert gauge == pytest.approx(flows, rel=1e-9)
        else:
            q[anchors] = 0.0
            free = np.setdiff1d(np.arange(n), anchors)
            exact = q[free] @ np.linalg.solve(dense[np.ix_(free, free)], q[free])
        assert tree.flow_norm(q) ** 2 >= exact * (1 - 1e-9)
        kept = ("order", "parent_position", "weight", "resistance", "roots")
        fields = [getattr(tree, f) for f in kept]
        depth = np.zeros(n, dtype=int)  # by position: parents come first (the tree's order)
        for k in range(tree.roots, n):
            depth[k] = depth[tree.parent_position[k]] + 1
        levels = np.concatenate([[0], np.cumsum(np.bincount(depth))])
        deep = module.SpanningTree(*fields, None)  # runs of the depth-first order
        shallow = module.SpanningTree(*fields, levels)  # level by level
        v = rng.standard_normal(n)
        np.testing.assert_allclose(deep.subtree_sums(q), shallow.subtree_sums(q), atol=1e-9)
        np.testing.assert_allclose(deep.path_sums(v), shallow.path_sums(v), atol=1e-9)
        walked = np.zeros(n)  # the path sums walked parent by parent
        for k in range(tree.roots, n):
            walked[k] = walked[tree.parent_position[k]] + v[k]
        np.testing.assert_allclose(deep.path_sums(v), walked, atol=1e-9)
    path = ro.Problem.from_arrays(np.arange(9), np.arange(1, 10), np.ones(9), np.arange(1.0, 10))
    q = rng.standard_normal(10)
    q -= q.mean()
    exact = q @ np.linalg.pinv(path.normal.L.toarray()) @ q
    assert module.spanning_tree(path.adjacency).flow_norm(q) ** 2 == pytest.approx(exact)


def test_measurements_that_cancel_exactly_give_x_star_zero_exactly():
    """Both directions of one edge measured 1: ``x~ = 0`` exactly, so ``x* = 0`` and
    sparse-direct's 0 is certified; where float64 alone cancels (1e16 + 1 - 1e16 rounds to
    0 but is 1), no answer is."""
    exact = ro.Problem.from_arrays([0, 1], [1, 0], [1.0, 1.0])
    solution = ro.solve(exact, "sparse-direct")
    assert solution.status is ro.Status.CONVERGED and solution.error_bound == 0.0
    rounded = ro.Problem.from_arrays([0, 1, 0], [1, 0, 1], [1e16, 1e16, 1.0])
    assert not np.any(rounded.normal.xt)
    assert ro.solve(rounded, "sparse-direct").status is ro.Status.INACCURATE
    # weights and values whose products round: 0.1 * 3 is not 0.3, yet the pair cancels
    products = ro.Problem.from_arrays([0, 1], [1, 0], [0.1, 0.1], [3.0, 3.0])
    assert ro.solve(products, "sparse-direct").status is ro.Status.CONVERGED


@pytest.mark.parametrize("seed", range(4))
def test_each_way_of_summing_the_residual_bounds_its_own_round_off(seed):
    """``r = L x - x~ / 2`` taken three ways, in rationals against what each claims: the
    assembled matrix's product within its bound by node of the exact residual of the
    measurements; the fluxes' sums (float64, longdouble) within theirs of the exact sums of
    the fluxes as computed (a flux's own error is routed by its edge, a separate energy term:
    ``_residual``). Hostile on purpose: weights over 1e-6..1e6, repeated measurements of an
    edge, offsets of 1e8 in ``x`` (so ``|L| |x|`` is ten orders above the residual)."""
    from relest_opt.core.certify import Sums, _rows

    rng = np.random.default_rng(seed)
    n, m = 30, 120
    src, dst = rng.integers(0, n, m), rng.integers(0, n, m)
    keep = src != dst
    src, dst = np.r_[src[keep], np.arange(n - 1)], np.r_[dst[keep], np.arange(1, n)]
    src, dst = np.r_[src, src[:10]], np.r_[dst, dst[:10]]  # ten edges measured again
    weights = 10.0 ** rng.uniform(-6, 6, src.size)
    values = rng.normal(size=src.size)
    problem = ro.Problem.from_arrays(src, dst, values, weights, n=n)
    x = 1e8 + rng.normal(size=n)
    computed = weights * (x[dst] - x[src]) - weights * values  # the fluxes as _residual has

    def summed(fluxes):  # C^T f / 2, exactly
        total = [Fraction(0)] * n
        for s, d, f in zip(src, dst, fluxes, strict=True):
            total[d] += f / 2
            total[s] -= f / 2
        return total

    exact = summed(Fraction(w) * (Fraction(x[d]) - Fraction(x[s]) - Fraction(y))
                   for s, d, w, y in zip(src, dst, weights, values, strict=True))  # fmt: skip
    of_fluxes = summed(Fraction(f) for f in computed)
    for how in Sums:
        residual, eta, _, _ = _rows(problem, x, None, how)
        exact = exact if how is Sums.PRODUCT else of_fluxes
        if how is Sums.EXTENDED:  # its float64 copy's rounding is the caller's (round_off)
            eta = eta + np.finfo(float).eps * np.abs(residual)
        pairs = zip(residual, exact, strict=True)
        error = np.array([abs(Fraction(r) - e) for r, e in pairs], dtype=float)
        assert np.all(error <= eta), (how, float(np.max(error / eta)))


def test_the_next_look_is_where_the_seen_decay_reaches_the_aim():
    """``_due``: from a loose term of 1000 at step 0 to 100 at step 4 (10x in 4 steps), an
    aim of 1 is 8 steps on, capped at the steps taken so far (4); no decay seen: that many;
    already at the aim: the next step."""
    from relest_opt.core.certify import _due

    assert _due((0, 1000.0), (4, 100.0), 10.0) == 4
    assert _due((0, 1000.0), (8, 10.0), 1.0) == 4  # 100x in 8: 10x more is 4 steps
    assert _due((0, 1000.0), (4, 100.0), 1.0) == 4  # 8 at the seen rate, capped at 4
    assert _due((4, 100.0), (5, 100.0), 1.0) == 5  # no progress: as many as so far
    assert _due((4, 100.0), (6, 1.0), 2.0) == 1  # at the aim already


def test_further_steps_stop_near_their_aim_and_the_bound_holds():
    """Past the budget (the loose term over LOOSE times the estimate), the steps look again
    where the seen decay reaches AIM times the estimate and stop within LOOSE of it; the bound
    stays above the true error (Jacobi steps on a 60 x 60 grid, a budget of 8: 16 steps, the
    bound 46x its estimate, 42x the true error, where chasing SHARP took 32)."""
    from relest_opt.core.certify import AIM, EXTEND, LOOSE, MIN_STEPS
    from relest_opt.graphs import index_from_spec

    problem = ro.Problem.simulate(index_from_spec("grid:60:60"), seed=0)
    reference = ro.solve(problem, "sparse-direct").x
    x = ro.solve(problem, "cg", tol=1e-8).x
    inverse = 1.0 / problem.normal.L.diagonal()
    bound = ro.error_bound(problem, x, preconditioner=lambda v: inverse * v, iterations=1)
    error = _relative_error(problem, x, reference)
    assert error <= bound.value <= (1.0 + LOOSE) * bound.estimate * 1.01
    assert MIN_STEPS < bound.steps < EXTEND * MIN_STEPS  # extended, and stopped on its aim
    assert bound.value > (1.0 + AIM) / 10 * bound.estimate  # not chased to SHARP


def test_a_bound_without_a_floor_keeps_correcting_so_auto_can_continue():
    """On a 150 x 150 anisotropic grid at the low tier approx-chol's answer is 20-30% off: a
    bound over half the spread has no floor on ``x*``'s and reads infinite, from which auto
    cannot size a tighter tolerance. The correction goes on until it has one (it had stopped
    at 8 steps, within LOOSE of the estimate, and auto said inaccurate); auto then certifies."""
    from relest_opt.graphs import index_from_spec

    problem = ro.Problem.simulate(index_from_spec("aniso:150:150"), seed=0)
    solution = ro.solve(problem, "auto", accuracy="low")
    assert solution.status is ro.Status.CONVERGED
    reference = ro.solve(problem, "sparse-direct").x
    error = _relative_error(problem, solution.x, reference)
    assert error <= solution.error_bound <= ERROR_BOUND_LIMIT


@pytest.mark.parametrize("n", [60, 40_000])
def test_a_long_path_is_rooted_at_its_middle_walked_or_lifted(n):
    """The tree's root on a path is its middle, whether the double sweep's depth is walked
    (59 hops, within the walk's 64) or found by pointer jumping and binary lifting (39,999
    hops, beyond a fifth of the nodes): every node's resistance to it at most ``n / 2``."""
    from relest_opt.core.tree import spanning_tree

    problem = ro.Problem.simulate(nx.path_graph(n), seed=0)
    tree = spanning_tree(problem.adjacency)
    assert abs(int(tree.order[0]) - (n - 1) / 2) <= 1
    weight = float(problem.adjacency.data[0])
    assert tree.resistance.max() * weight <= n / 2 + 1
