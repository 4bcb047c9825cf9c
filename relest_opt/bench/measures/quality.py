"""How good an estimate is (``reports/quality/``): the error-scaling laws of a lattice's effective
resistance, exact and estimated variances beside GTSAM's ``Marginals`` (timed in one process),
a variance map, and estimators' error against the true states.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt.bench.measures.base import Measurement, Reference
from relest_opt.core import options as opt
from relest_opt.core.errors import InvalidProblem
from relest_opt.core.problem import Problem
from relest_opt.core.solve import solve


# ---------------------------------------------------------------------- estimation quality
def unit_problem(problem: Problem) -> Problem:
    """One unit-weight measurement per edge of the problem's graph (values 0): its
    variances are the graph's effective resistances (they do not depend on the values).
    The edges in a canonical order, whatever built the graph (by stride ``v - u``, the
    longest first, then by tail ``u``: a row-major lattice's axes in turn), so that an
    estimate's random probes, drawn per measurement, are the same draw."""
    index = problem.structure
    a, b = np.asarray(index.edge_u), np.asarray(index.edge_v)
    u, v = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((u, u - v))  # canonical: by stride, the longest first, then by tail
    u, v = u[order], v[order]
    return Problem.from_arrays(u, v, np.zeros(u.size), n=problem.n)


def _lattice_sides(problem: Problem) -> tuple[int, ...]:
    from relest_opt.graphs.specs import parse_spec

    spec = str(problem.origin.get("spec", ""))
    family, args, _ = parse_spec(spec) if spec else ("", (), {})
    if family == "path":
        return (int(args[0]),)
    if family in ("grid", "grid3"):
        return tuple(int(a) for a in args)
    raise InvalidProblem(f"resistance-law measures paths and grids, not {spec or 'this graph'!r}")


def resistance_law(
    problem: Problem, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """The error-scaling law of a lattice (a path, a 2-D or a 3-D grid, row-major): the
    variance of the node ``d`` steps from the centre along the first axis, d = 1 ..
    ``reach``, with the centre anchored and one unit-weight measurement per edge
    (:func:`unit_problem`: the effective resistance). Paths and 2-D grids by selected
    inversion (``uncertainty``), 3-D grids by one solve per node on the axis
    (``covariance``); the seconds it took are kept."""
    import relest_opt as ro  # the quality wing's public functions

    settings = RESISTANCE.merge(options)
    sides = _lattice_sides(problem)
    reach = settings["reach"]
    if sides[0] // 2 + reach >= sides[0]:
        raise InvalidProblem(f"resistance-law: reach {reach} leaves the lattice {sides}")
    lattice = unit_problem(problem)
    centre = int(np.ravel_multi_index(tuple(s // 2 for s in sides), sides))
    along = [
        int(np.ravel_multi_index((sides[0] // 2 + d, *(s // 2 for s in sides[1:])), sides))
        for d in range(1, reach + 1)
    ]
    start = time.perf_counter()
    if len(sides) < 3:
        variance = ro.uncertainty(lattice, anchors=[centre]).variance[along]
        method = "selected inversion"
    else:
        variance = ro.covariance(lattice, [(i, i) for i in along], anchors=[centre])
        method = "one solve per node"
    info = {
        "sides": list(sides),
        "d": list(range(1, reach + 1)),
        "variance": np.asarray(variance, dtype=float).tolist(),
        "method": method,
        "seconds": time.perf_counter() - start,
    }
    return Measurement(None, info)


def kernel_name() -> str:
    """How the selected inversion runs here: numba's compiled kernel or numpy's."""
    try:
        import numba
    except ImportError:
        return "numpy (numba not installed: `pip install 'relest-opt[fast]'` is ~7x faster)"
    return f"compiled by numba {numba.__version__} (compiled before timing)"


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    free = b > 0
    return float(np.max(np.abs(a[free] - b[free]) / b[free]))


def _coverage(estimate: Any, exact: np.ndarray) -> float:
    free = exact > 0
    return float(np.mean(np.abs(estimate.variance - exact)[free] <= 3.0 * estimate.error[free]))


def gtsam_marginals(problem: Problem) -> tuple[float, np.ndarray] | None:
    """GTSAM 4.3's ``Marginals`` with a prior of sigma 1e-6 on the anchor (node index 0), one
    ``marginalCovariance`` per key: (seconds, variances); None when GTSAM is not installed."""
    try:
        import gtsam
    except ImportError:
        return None
    sigma = 1e-6
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    models: dict[float, Any] = {}
    for s, d, y, w in zip(problem.src, problem.dst, problem.values, problem.weights, strict=True):
        model = models.setdefault(float(w), gtsam.noiseModel.Isotropic.Precision(1, float(w)))
        graph.add(gtsam.BetweenFactorDouble(int(s), int(d), float(y), model))
    graph.add(gtsam.PriorFactorDouble(0, 0.0, gtsam.noiseModel.Isotropic.Sigma(1, sigma)))
    for k in range(problem.n):
        values.insert(k, 0.0)
    start = time.perf_counter()
    marginals = gtsam.Marginals(graph, values)
    variance = np.array([marginals.marginalCovariance(k)[0, 0] for k in range(problem.n)])
    return time.perf_counter() - start, variance - sigma**2


def uncertainty_timing(
    problem: Problem, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """Each node's variance computed exactly (selected inversion, ``ro.uncertainty``) and
    estimated (``probes`` random projections, with standard errors), on the problem or, with
    ``unit_edges``, on one unit-weight measurement per edge of its graph; with ``anchored``,
    node 0 anchored (else the minimum-norm gauge). Exact and, with ``gtsam``, GTSAM's
    ``Marginals`` are timed ``timing_repeats`` times each, side by side in this one process
    (every time kept, the median run's variances compared); the selected inversion's kernel
    is compiled on a small grid before any timing. Kept: the times, the estimate's largest
    and median relative error against exact, its coverage (exact within 3 stated standard
    errors) and GTSAM's largest relative error."""
    from relest_opt import uncertainty  # the quality wing's public function

    settings = UNCERTAINTY.merge(options)
    target = unit_problem(problem) if settings["unit_edges"] else problem
    uncertainty(unit_problem(Problem.simulate(_small_grid(), seed=0)))  # compile the kernel
    anchors = [target.nodes[0]] if settings["anchored"] else None
    repeats = settings["timing_repeats"]
    runs = [uncertainty(target, anchors=anchors) for _ in range(repeats)]
    exact = sorted(runs, key=lambda r: r.seconds)[repeats // 2]  # the median run
    estimate = uncertainty(
        target, "estimate", anchors=anchors, probes=settings["probes"], seed=settings["seed"]
    )
    info: dict[str, Any] = {
        "n": target.n,
        "kernel": kernel_name(),
        "exact_s": exact.seconds,
        "exact_seconds": [r.seconds for r in runs],
        "estimate_s": estimate.seconds,
        "probes": estimate.probes,
        "estimate_error": _relative(estimate.variance, exact.variance),
        "median_error": float(
            np.median(
                np.abs(estimate.variance - exact.variance)[exact.variance > 0]
                / exact.variance[exact.variance > 0]
            )
        ),
        "coverage": _coverage(estimate, exact.variance),
        "gtsam_s": None,
        "gtsam_seconds": None,
        "gtsam_error": None,
    }
    if settings["gtsam"]:
        timed = [gtsam_marginals(target) for _ in range(repeats)]
        if timed[0] is not None:
            seconds, variance = sorted(timed, key=lambda g: g[0])[repeats // 2]
            info.update(
                gtsam_s=seconds,
                gtsam_seconds=[t[0] for t in timed],
                gtsam_error=_relative(variance, exact.variance),
            )
    return Measurement(None, info)


def _small_grid() -> Any:
    from relest_opt.graphs import index_from_spec

    return index_from_spec("grid:3:3")


def variance_map(
    problem: Problem, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A map of each node's standard deviation (exact, in units of one measurement's noise
    sd) with the node nearest ``anchor_near`` anchored, on a problem whose true states are
    planar positions (a data set's ``coordinate=xy``): the positions, the edges, the sd per
    node, the anchor and the noise sd (``origin['noise_sigma']``), what the figure draws."""
    from relest_opt import uncertainty

    settings = MAP.merge(options)
    xy = np.asarray(problem.true_states, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InvalidProblem("variance-map needs planar true states (a data set's coordinate=xy)")
    anchor = int(np.argmin(np.hypot(*(xy - settings["anchor_near"]).T)))
    result = uncertainty(problem, anchors=[problem.nodes[anchor]])
    index = problem.structure
    info = {
        "x": xy[:, 0].tolist(),
        "y": xy[:, 1].tolist(),
        "edges": [np.asarray(index.edge_u).tolist(), np.asarray(index.edge_v).tolist()],
        "sd": np.sqrt(result.variance).tolist(),
        "anchor": anchor,
        "noise_sigma": problem.origin.get("noise_sigma"),
        "seconds": result.seconds,
    }
    return Measurement(None, info)


def rms_error(problem: Problem, x: np.ndarray) -> float:
    """RMS of the estimate's error against the true states, both with their means removed."""
    e = np.asarray(x) - problem.true_states
    return float(np.sqrt(np.mean((e - e.mean()) ** 2)))


def truth_error(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """The solver's estimate against the problem's true states: its RMS error in a common
    gauge (:func:`rms_error`), and the mean of the nodes' variances per unit noise variance
    (the diagonal of ``(C^T W C)^+``, what the covariance predicts; :func:`_mean_variance`)."""
    sol = solve(problem, solver, **options)
    info = {"rms": rms_error(problem, sol.x), "mean_variance": _mean_variance(problem)}
    return Measurement(sol, info)


DENSE_VARIANCE = 2000  # nodes: up to this, truth-error computes the mean variance densely


def _mean_variance(problem: Problem) -> float | None:
    """mean diag (C^T W C)^+ (``ro.uncertainty``'s minimum-norm variances, averaged) by a
    dense pseudo-inverse, on problems of at most 2000 nodes (None beyond)."""
    if problem.n > DENSE_VARIANCE:
        return None
    n, src, dst = problem.n, np.asarray(problem.src), np.asarray(problem.dst)
    w = np.asarray(problem.weights, dtype=float)
    normal = np.zeros((n, n))
    np.add.at(normal, (src, src), w)
    np.add.at(normal, (dst, dst), w)
    np.add.at(normal, (src, dst), -w)
    np.add.at(normal, (dst, src), -w)
    return float(np.mean(np.diag(np.linalg.pinv(normal, hermitian=True))))


RESISTANCE = opt.Schema(
    "measurement resistance-law",
    {"reach": opt.Count(10, "steps from the centre along the first axis", low=1)},
)


UNCERTAINTY = opt.Schema(
    "measurement uncertainty",
    {
        "unit_edges": opt.Flag(False, "one unit-weight measurement per edge of the graph"),
        "anchored": opt.Flag(True, "node 0 anchored (else the minimum-norm gauge)"),
        "probes": opt.Count(200, "random projections of the estimate", low=2),
        "seed": opt.Count(0, "the estimate's probes' seed", low=0),
        "timing_repeats": opt.Count(3, "timed runs of exact (and GTSAM), the median kept", low=1),
        "gtsam": opt.Flag(False, "also GTSAM's Marginals, timed beside exact"),
    },
)


MAP = opt.Schema(
    "measurement variance-map",
    {"anchor_near": opt.Pair([0.0, 0.0], "the anchor: the node nearest this position")},
)
