"""Measurements a sweep entry can ask for instead of a plain timed solve (``measure = NAME``).

A plain run solves the problem ``repeats`` times and checks the estimate against the
reference. Some questions need more of one run than its verdict: how fast a distributed
scheme approaches the centralized solution x* (its error at every checked step), how many
messages it sent, how it does when the measurements carry heterogeneous, known noise. A
measurement answers one of them inside the isolated run, so the answer is stored in the run's
:class:`~relest_opt.core.record.Record` (``info``) with the run's provenance, resumes with the
sweep and passes the gate like any other run, and a report only renders records.

Every measurement takes the problem, the solver (a name or a class), the entry's options and
``reference()`` (x*, the reference's estimate of this problem, from the run's cache) and
returns a :class:`Measurement`. Some need no solver (a spectral summary: ``spectra``,
``ring-closed-forms``): their entry names none, the solver passed is ``None``, the
measurement's :class:`Measure` declares the schema of its options (the core's
:class:`~relest_opt.core.options.Option` types, as a solver's ``schema``), and the record's
status is ``measured``. :data:`MEASURES` maps each name to its :class:`Measure`, which also
says whether the run builds the networkx graph (``graph``: the paper's measurements draw it;
the others build index arrays, as a plain run does, so their problems are a plain run's).

Timings that a report sets side by side (exact variances beside GTSAM's ``Marginals``) are
taken in one measurement, so in one process, each repeated as its options say and every time
kept in the record; problems the graph specs do not describe come from the graph family's
keys (``noise``, ``outliers``, ``outlier_sds``, :mod:`relest_opt.bench.sweep`) or from the
measurement (``unit_edges``: one unit-weight measurement per edge, the effective resistance).

A measurement may start processes of its own: ``mpi-step`` runs ``mpiexec -n RANKS
relest-opt mpi`` on the run's graph spec (``Measure.problem = False``: the run builds no
problem, the ranks build their parts; the function gets a :class:`Drawn`). The run's time
limit covers the whole mpiexec; when the runner kills the run's process group at that limit,
mpiexec goes with it (and with the run's process, ``PR_SET_PDEATHSIG``), and the ranks, which
Hydra starts in sessions of their own, watch the run's process and kill themselves once it is
gone (:func:`mpi_rank`): a killed run leaves no process behind.

The error of an iterate is the one the paper's comparisons use:
``max_i |x_i - x*_i|`` after removing each vector's mean, over the spread
``max_i |x*_i - mean x*|`` (:func:`relative_errors`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from relest_opt.core import options as opt
from relest_opt.core.agreement import agreement
from relest_opt.core.errors import InvalidOption, InvalidProblem
from relest_opt.core.problem import Problem
from relest_opt.core.record import agreement_fields
from relest_opt.core.solve import solve
from relest_opt.core.solver import Solution

TARGET = 1e-8  # "iterations": the first checked step at this relative error
WINDOW = (1e-4, 1e-12)  # "measured rate": the slope of log error between these levels
MAX_STEPS = 200_000
MAX_STATES = 2000  # states a convergence run keeps: long runs are checked every k-th step
NON_CONVERGENT_STEPS = 5000  # the budget of a scheme predicted not to converge
CURVE_POINTS = 400  # points of a stored error curve
SMALL_GRAPH = 12  # nodes: a trace of a graph this small keeps its states (and its edges)


@dataclass
class Measurement:
    """One measured run: the solution the record describes (None when the measurement needs
    no solver), what the report reads (stored in the record's ``info`` beside the solution's
    own), and the agreement fields when the measurement checked the estimate itself (against
    another problem's optimum)."""

    solution: Solution | None  # None: a measurement that needs no solver
    info: dict[str, Any] = field(default_factory=dict)
    agreement: dict[str, Any] | None = None


Reference = Callable[[], np.ndarray]


def relative_errors(states: np.ndarray, x_star: np.ndarray) -> np.ndarray:
    """The error of each row of ``states`` (common gauge, relative to x*'s spread)."""
    centered = x_star - x_star.mean()
    diff = states - states.mean(axis=1, keepdims=True) - centered
    return np.max(np.abs(diff), axis=1) / np.max(np.abs(centered))


def measured_rate(errors: np.ndarray, steps: np.ndarray) -> float | None:
    """Per-step rate from the slope of ``log error`` between the window's two levels."""
    hi, lo = WINDOW
    inside = (errors <= hi) & (errors >= lo)
    if inside.sum() < 3:
        return None
    slope = np.polyfit(steps[inside], np.log(errors[inside]), 1)[0]
    return float(math.exp(slope))


def convergence(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A synchronous scheme run to error 1e-12 or its budget (1.5 x the steps its predicted
    rate needs to 1e-13, or 5000 steps when it predicts no convergence): the steps to error
    1e-8, the measured and the predicted rate, and the gauge offset of the raw estimate."""
    x_star = reference()
    predicted = solve(problem, solver, **{**options, "max_iter": 0}).info.get("predicted_rate")
    budget = NON_CONVERGENT_STEPS
    if predicted is not None and predicted < 1:
        budget = min(MAX_STEPS, int(1.5 * math.log(1e-13) / math.log(predicted)) + 200)
    every = max(1, budget // MAX_STATES)
    run = {"max_iter": budget, "tol": 1e-14, "record_states": True, "check_every": every}
    sol = solve(problem, solver, **{**run, **options})
    errors = relative_errors(sol.trace.states, x_star)
    steps = np.arange(errors.size) * every
    steps[-1] = min(steps[-1], sol.iterations)
    reached = np.flatnonzero(errors <= TARGET)
    info = {
        "steps_to_target": int(steps[reached[0]]) if reached.size else None,
        "predicted_rate": predicted,
        "measured_rate": measured_rate(errors, steps),
        "raw_offset": float(abs(sol.x.mean() - x_star.mean())),
    }
    return Measurement(sol, info)


def gossip_rounds(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """An asynchronous gossip run: the rounds of ``n`` ticks to error 1e-8, and the gauge
    offset of the raw estimate."""
    x_star = reference()
    sol = solve(problem, solver, **{"tol": 1e-14, "record_states": True, **options})
    errors = relative_errors(sol.trace.states, x_star)
    reached = np.flatnonzero(errors <= TARGET)
    ticks = np.arange(errors.size) * sol.trace.every
    rounds = None if not reached.size else math.ceil(ticks[reached[0]] / problem.n)
    info = {"rounds_to_target": rounds, "raw_offset": float(abs(sol.x.mean() - x_star.mean()))}
    return Measurement(sol, info)


def messages(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """The error against the messages sent: a synchronous scheme sends 2m a step (whether or
    not they arrive); a gossip reports its own count at each check (``messages_at_checks``).
    The curve is stored thinned to at most 400 points spaced evenly in log(messages), the first
    and the last kept."""
    x_star = reference()
    sol = solve(problem, solver, **{"tol": 1e-12, "record_states": True, **options})
    errors = relative_errors(sol.trace.states, x_star)
    if "messages_at_checks" in sol.info:
        sent = np.asarray(sol.info.pop("messages_at_checks"), dtype=float)
    else:
        sent = np.arange(errors.size) * sol.trace.every * 2.0 * problem.m
    keep = np.unique(np.geomspace(1, errors.size, CURVE_POINTS).astype(int) - 1)
    info = {"curve_messages": sent[keep].tolist(), "curve_errors": errors[keep].tolist()}
    return Measurement(sol, info)


def heterogeneous(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """Heterogeneous noise with known variances on the problem's graph: each direction of each
    edge gets its own noise sd from U(0.01, 0.3) and weight 1/sd^2 (drawn with the problem's
    seed); the scheme is checked against the weighted least-squares optimum, and the RMS errors
    of the weighted and the unweighted optimum against the true states are kept."""
    weighted, plain, truth = _heterogeneous_problems(problem)
    x_w = solve(weighted, "sparse-direct").x
    x_u = solve(plain, "sparse-direct").x
    sol = solve(weighted, solver, **options)
    check = agreement(weighted, x_w, sol)
    centered = truth - truth.mean()
    info = {
        "rms_weighted": float(np.sqrt(np.mean((x_w - x_w.mean() - centered) ** 2))),
        "rms_unweighted": float(np.sqrt(np.mean((x_u - x_u.mean() - centered) ** 2))),
    }
    return Measurement(sol, info, agreement_fields(check, "sparse-direct (weighted)"))


def _heterogeneous_problems(problem: Problem) -> tuple[Problem, Problem, np.ndarray]:
    graph = problem.graph  # a measured run's problem keeps its networkx graph (runner)
    rng = np.random.default_rng(problem.origin.get("seed", 0))
    truth = rng.uniform(-1, 1, graph.number_of_nodes())
    values, weights = {}, {}
    for i, j in graph.edges:
        for a, b in ((i, j), (j, i)):
            sd = rng.uniform(0.01, 0.3)
            values[a, b] = truth[b] - truth[a] + rng.normal(0, sd)
            weights[a, b] = 1.0 / sd**2
    weighted = Problem.from_measurements(graph, values, weights)
    return weighted, Problem.from_measurements(graph, values), truth


def _thinned(size: int) -> np.ndarray:
    """Indices of at most CURVE_POINTS of ``size`` points, evenly spaced in log(step + 1),
    the first and the last kept (all of them when there are fewer)."""
    if size <= CURVE_POINTS:
        return np.arange(size)
    return np.unique(np.geomspace(1, size, CURVE_POINTS).astype(int) - 1)


def trace(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A run with its states kept (for a fixed budget: ``max_iter`` with ``tol = 1e-300``),
    and the curves the paper's figures draw, per kept step: the cost gap phi(x) - phi(x*)
    (:meth:`Problem.cost_gap`, exact as (x - x*)^T L (x - x*)), the MSE of eq. (20) against
    x* as defined (``mse``) and with both centred first (``mse_gauge``), and the plateau
    (d^T x*/1^T d)^2 that the MSE of a degree-weighted limit reaches. Curves are thinned to
    at most 400 points (as :func:`messages`); on graphs of at most 12 nodes the states
    themselves are kept too, with the graph's nodes and edges (to draw it)."""
    x_star = reference()
    sol = solve(problem, solver, **{"record_states": True, **options})
    states = sol.trace.states
    steps = np.arange(states.shape[0]) * sol.trace.every
    steps[-1] = min(steps[-1], sol.iterations)
    mse = np.mean((states - x_star) ** 2, axis=1)
    centred = states - states.mean(axis=1, keepdims=True)
    mse_gauge = np.mean((centred - x_star) ** 2, axis=1)
    d = problem.distributed.degrees
    keep = _thinned(states.shape[0])
    info: dict[str, Any] = {
        "steps": steps[keep].tolist(),
        "cost_gap": np.asarray(problem.cost_gap(states, x_star))[keep].tolist(),
        "mse": mse[keep].tolist(),
        "mse_gauge": mse_gauge[keep].tolist(),
        "plateau": float((d @ x_star / d.sum()) ** 2),
    }
    if problem.n <= SMALL_GRAPH:
        info["states"] = states[keep].tolist()
        if problem.graph is not None:
            info["nodes"] = list(problem.graph.nodes)
            info["edges"] = [list(edge) for edge in problem.graph.edges]
    return Measurement(sol, info)


def _summary(graph: Any) -> dict[str, Any]:
    from relest_opt.core.spectral import diameter_rate_bound, spectral_summary

    s = spectral_summary(graph)
    return {
        "n": s.n,
        "diameter": s.diameter,
        "lambda_1": s.lambda_1,
        "lambda_max": s.lambda_max,
        "sigma": s.sigma,
        "eta_star": s.eta_star,
        "rate_sigma0": s.rate_sigma0,
        "rate_eta_star": s.rate_eta_star,
        "is_bipartite": s.is_bipartite,
        "diameter_rate_bound": diameter_rate_bound(s.n, s.diameter),
    }


DRAWN = ("diameter", "eta_star", "rate_sigma0", "rate_eta_star")  # kept per draw


def spectra(
    problem: Problem, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """The spectral summary of the problem's graph (``spectral_summary``: diameter, lambda_1,
    lambda_max, sigma, eta*, the rates of Sigma_0 and Sigma_eta*, bipartiteness) and eq. (25)'s
    bound from the diameter (``diameter_rate_bound``). The quantities of Table II are also kept
    per draw under ``drawn``: with ``draws = N > 1`` the graph is drawn with the seeds s,
    s + 1, ..., s + N - 1 (s: the ``seed=`` of its spec, the run's seed), so one run holds a
    random family's distribution; with the default 1, the problem's graph is the one draw."""
    settings = SPECTRA.merge(options)
    graph = problem.graph
    info: dict[str, Any] = _summary(graph)
    drawn, seeds = [info], [problem.origin.get("seed")]
    if settings["draws"] > 1:
        from relest_opt.graphs.specs import FAMILIES, parse_spec

        spec = graph.graph.get("spec", "")
        family, args, kwargs = parse_spec(spec)
        if "seed" not in kwargs:
            raise InvalidProblem(f"spectra: draws > 1 needs a graph spec with seed=, got {spec!r}")
        seeds = [kwargs["seed"] + k for k in range(settings["draws"])]
        build = FAMILIES[family].build
        drawn = [_summary(build(*args, **{**kwargs, "seed": seed})) for seed in seeds]
    info["drawn"] = {"seeds": seeds, **{key: [d[key] for d in drawn] for key in DRAWN}}
    return Measurement(None, info)


RING_KEYS = ("lambda_1", "lambda_max", "sigma", "eta_star", "rate_eta_star")


def ring_closed_forms(
    problem: Problem, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """Table I: the ring's closed forms (``ring_closed_form``) against ``spectral_summary`` of
    the ring C_k for k = ``smallest`` .. n (n: the problem's ring): the largest discrepancy of
    each quantity (``worst``), the numerical and the closed-form r_eta* of every k (Figure 1),
    and the closed and the n -> inf forms at the sizes ``at`` (the table's columns)."""
    from relest_opt.core.spectral import ring_closed_form, spectral_summary
    from relest_opt.graphs import ring

    settings = RING.merge(options)
    spec = problem.graph.graph.get("spec", "") if problem.graph is not None else ""
    if not spec.startswith("ring:"):
        raise InvalidProblem(f"ring-closed-forms measures rings, not {spec or 'this graph'!r}")
    sizes = list(range(settings["smallest"], problem.n + 1))
    worst = dict.fromkeys(RING_KEYS, 0.0)
    numeric, closed = [], []
    for k in sizes:
        form, summary = ring_closed_form(k), spectral_summary(ring(k))
        for key in RING_KEYS:
            worst[key] = max(worst[key], abs(form[key] - getattr(summary, key)))
        numeric.append(summary.rate_eta_star)
        closed.append(form["rate_eta_star"])
    info = {
        "sizes": sizes,
        "worst": worst,
        "rate_numeric": numeric,
        "rate_closed": closed,
        "forms": {
            str(k): {
                "closed": ring_closed_form(k),
                "asymptotic": ring_closed_form(k, asymptotic=True),
            }
            for k in settings["at"]
        },
    }
    return Measurement(None, info)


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


def robust_error(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A robust estimate against the true states (:func:`rms_error`), and the number of
    planted outliers (``outlier_mask``)."""
    sol = solve(problem, solver, **options)
    mask = problem.outlier_mask
    info = {"rms": rms_error(problem, sol.x), "planted": int(mask.sum()) if mask is not None else 0}
    return Measurement(sol, info)


def planted_tls(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A robust solver's estimate (GNC with TLS) against the TLS fixed point reached from the
    planted inlier set: least squares on the inliers, then TLS reweighting (the solver's
    scale, floor 1e-12) until the iterates move less than 1e-13 (at most 100 steps); the
    TLS cost and the RMS error against the truth of each."""
    from relest_opt.core.robust import Loss, reweighted, robust_cost

    sol = solve(problem, solver, **options)
    loss = Loss(str(sol.options.get("loss", "tls")), sol.options["scale"])
    inliers = (~problem.outlier_mask).astype(float)
    x = solve(reweighted(problem, inliers, floor=1e-12), "sparse-direct").x
    steps = 0
    for steps in range(1, 101):  # noqa: B007 - TLS iterations from the planted inlier set
        step = reweighted(problem, loss.weight(problem.residuals(x)), floor=1e-12)
        new = solve(step, "sparse-direct").x
        if np.max(np.abs(new - x)) < 1e-13:
            break
        x = new
    info = {
        "solver_cost": float(robust_cost(problem, sol.x, loss)),
        "solver_rms": rms_error(problem, sol.x),
        "planted_cost": float(robust_cost(problem, x, loss)),
        "planted_rms": rms_error(problem, x),
        "planted_steps": steps,
    }
    return Measurement(sol, info)


def detection(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """``ro.diagnose`` at the solver's estimate: the suspects (whitened residual over 3
    robust noise scales) scored against the planted outliers (precision, recall, flagged,
    planted), the robust noise scale beside the true noise sd (``origin``), and the Hodge
    shares of the measurement flow."""
    from relest_opt import diagnose

    sol = solve(problem, solver, **options)
    found = diagnose(problem, sol.x, hodge=True)
    score = found.score(problem.outlier_mask)
    info: dict[str, Any] = {
        "precision": score.precision,
        "recall": score.recall,
        "flagged": score.flagged,
        "planted": score.planted,
        "sigma": found.sigma,
        "noise_sd": problem.origin.get("noise_sd", problem.origin.get("noise_sigma")),
    }
    if found.hodge is not None:
        info.update(hodge=dict(found.hodge.shares), triangles=found.hodge.triangles)
    return Measurement(sol, info)


@dataclass(frozen=True)
class Sizes(opt.Option):
    """A non-empty list of integers >= ``low``."""

    low: int = 3

    def check(self, solver: str, name: str, value: Any, problem: Any = None) -> list[int]:
        fine = isinstance(value, (list, tuple)) and bool(value)
        integers = fine and all(
            isinstance(k, int) and not isinstance(k, bool) and k >= self.low for k in value
        )
        if not integers:
            raise InvalidOption(
                f"{solver}: {name}={value!r} is not accepted; {name} must be {self.describe()}"
            )
        return [int(item) for item in value]

    def _describe(self) -> str:
        return f"a non-empty list of integers >= {self.low}"

    def refused(self) -> list[Any]:
        return [[], [self.low - 1], 5]


@dataclass(frozen=True)
class Point(opt.Option):
    """A pair of finite numbers (a position on a map)."""

    def check(self, solver: str, name: str, value: Any, problem: Any = None) -> list[float]:
        fine = isinstance(value, (list, tuple)) and len(value) == 2
        if not fine or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        ):
            raise InvalidOption(
                f"{solver}: {name}={value!r} is not accepted; {name} must be {self.describe()}"
            )
        return [float(v) for v in value]

    def _describe(self) -> str:
        return "a pair of finite numbers"

    def refused(self) -> list[Any]:
        return [[1.0], "here", [1.0, float("nan")]]


SPECTRA = opt.Schema(
    "measurement spectra",
    {"draws": opt.Count(1, "graphs drawn (seeds s .. s + draws - 1) for a random family", low=1)},
)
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
    {"anchor_near": Point([0.0, 0.0], "the anchor: the node nearest this position")},
)
RING = opt.Schema(
    "measurement ring-closed-forms",
    {
        "smallest": opt.Count(3, "the smallest ring compared (up to the problem's)", low=3),
        "at": Sizes([36, 37], "ring sizes whose closed forms the table prints"),
    },
)


# ---------------------------------------------------------------------- MPI
@dataclass(frozen=True)
class Drawn:
    """What a run that builds no problem (``Measure.problem = False``) hands its measurement:
    the graph spec, the seed and the family's problem keys."""

    spec: str
    seed: int
    problem: Mapping[str, Any]


def _bin(name: str) -> str:
    import sys
    from pathlib import Path

    return str(Path(sys.executable).with_name(name))


RANK = (
    "import sys; sys.path.pop(0); from relest_opt.bench.measures import mpi_rank; "
    "mpi_rank(sys.argv[1:])"
)
RUN_PID = "RELEST_OPT_RUN_PID"  # the run's process, which every rank watches


def mpi_rank(argv: list[str]) -> None:
    """A rank of a measured MPI run: ``cli ARGS`` (``relest-opt ARGS``) or ``module NAME``
    (``python -m NAME``).
    Hydra starts the ranks (and their proxy) in sessions of their own, out of reach of the
    runner's kill of the run's process group, so each rank watches the run's process and
    kills itself within half a second once that is gone."""
    import os
    import runpy
    import signal
    import sys
    import threading

    watched = int(os.environ[RUN_PID])

    def watch() -> None:
        while True:
            time.sleep(0.5)
            try:
                os.kill(watched, 0)
            except ProcessLookupError:
                os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, daemon=True).start()
    kind, *rest = argv
    module, args = (rest[0], rest[1:]) if kind == "module" else ("relest_opt", rest)
    sys.argv = [module, *args]  # as ``python -m MODULE ARGS`` (the command line: relest_opt)
    runpy.run_module(module, run_name="__main__", alter_sys=True)


def _mpiexec(ranks: int, rank: list[str]) -> str:
    """``mpiexec -n RANKS`` of a rank command (:func:`mpi_rank`) with BLAS/OpenMP pinned to
    one thread, its stdout. mpiexec stays in the run's process group (the runner kills that
    group when the run's time is up) and dies with the run's process
    (``PR_SET_PDEATHSIG``); the ranks watch the run's process (:func:`mpi_rank`). No timeout
    of its own: the run's limit is the one (a shorter one here would race the runner's)."""
    import os
    import signal
    import subprocess
    import sys

    from relest_opt.bench.environment import THREAD_VARIABLES

    def die_with_the_run() -> None:
        try:
            import ctypes

            ctypes.CDLL(None).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - not Linux
            pass

    env = {**os.environ, **dict.fromkeys(THREAD_VARIABLES, "1"), RUN_PID: str(os.getpid())}
    command = [_bin("mpiexec"), "-n", str(ranks), sys.executable, "-c", RANK, *rank]
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=die_with_the_run,  # safe: the run's process has no other threads
    )
    out, err = process.communicate()  # the run's time limit ends it (the runner's kill)
    if not out.strip():
        raise InvalidProblem(f"mpiexec {' '.join(rank[:3])} ... gave nothing: {err[-300:]}")
    return out


def mpi_step(
    problem: Drawn, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """``mpiexec -n RANKS relest-opt mpi`` on the run's graph spec and seed: ``solver`` with
    ``solver_options`` (a fixed number of steps: ``max_iter`` with a tolerance it never
    reaches), BLAS/OpenMP pinned to one thread; the seconds, messages and bytes per step (the
    largest rank's), the edge cut, the set-up time and the largest rank's peak memory. The
    ranks build their parts of the problem; this run builds none (``Measure.problem``)."""
    import json

    settings = MPI.merge(options)
    rank = ["cli", "mpi", "--graph", problem.spec, "--seed", str(problem.seed)]
    rank += ["--solver", settings["solver"], "--json"]
    for key, value in settings["solver_options"].items():
        rank += ["-o", f"{key}={value}"]
    report = json.loads(_mpiexec(settings["ranks"], rank))
    costs = report["mpi"]
    info = {
        "n": report["n"],
        "edges": report.get("edges"),
        "ranks": settings["ranks"],
        "steps": report["iterations"],
        "status": report["status"],
        "seconds_per_step": costs["seconds_per_iteration"],
        "messages_per_step": max(costs["messages_per_iteration_per_rank"]),
        "bytes_per_step": max(costs["bytes_per_iteration_per_rank"]),
        "edge_cut": costs["edge_cut"],
        "set_up_s": report["build_time"],
        "peak_mib": max(costs["peak_mib_per_rank"]),
    }
    return Measurement(None, info)


def mpi_pingpong(
    problem: Drawn, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """MPI's latency and bandwidth between two ranks on this machine
    (``mpiexec -n 2 python -m relest_opt.parallel.pingpong``); the run's graph is a token."""
    import json

    PINGPONG.merge(options)
    rank = ["module", "relest_opt.parallel.pingpong"]
    return Measurement(None, json.loads(_mpiexec(2, rank)))


@dataclass(frozen=True)
class Text(opt.Option):
    """A non-empty string."""

    def check(self, solver: str, name: str, value: Any, problem: Any = None) -> str:
        if not isinstance(value, str) or not value.strip():
            raise InvalidOption(
                f"{solver}: {name}={value!r} is not accepted; {name} must be {self.describe()}"
            )
        return value

    def _describe(self) -> str:
        return "a non-empty string"

    def refused(self) -> list[Any]:
        return ["", 3]


@dataclass(frozen=True)
class Table(opt.Option):
    """A table of option names to numbers, strings or booleans (a solver's options)."""

    def check(self, solver: str, name: str, value: Any, problem: Any = None) -> dict[str, Any]:
        fine = isinstance(value, Mapping) and all(
            isinstance(k, str) and isinstance(v, (int, float, str, bool)) for k, v in value.items()
        )
        if not fine:
            raise InvalidOption(
                f"{solver}: {name}={value!r} is not accepted; {name} must be {self.describe()}"
            )
        return dict(value)

    def _describe(self) -> str:
        return "a table of names to numbers, strings or booleans"

    def refused(self) -> list[Any]:
        return [[1], {"a": [1]}]


MPI = opt.Schema(
    "measurement mpi-step",
    {
        "ranks": opt.Count(2, "MPI processes", low=1),
        "solver": Text("sigma-eta", "the distributed scheme (relest-opt mpi --solver)"),
        "solver_options": Table({}, "its options (relest-opt mpi -o)"),
    },
)
PINGPONG = opt.Schema("measurement mpi-pingpong", {})


@dataclass(frozen=True)
class Measure:
    """A measurement by name: its function and, for one that needs no solver, the schema of
    its own options (``None``: the entry names a solver, which takes the options)."""

    function: Callable[..., Measurement]
    schema: opt.Schema | None = None
    graph: bool = True  # the run builds the networkx graph (False: index arrays, to scale)
    problem: bool = True  # the run builds the problem (False: its own processes do; Drawn)

    @property
    def needs_solver(self) -> bool:
        return self.schema is None

    def __call__(
        self, problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
    ) -> Measurement:
        return self.function(problem, solver, options, reference)

    def check(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """The options of a solver-free measurement checked (unknown names and values out of
        range refused, :class:`~relest_opt.core.errors.InvalidOption`)."""
        if self.schema is None:
            raise InvalidOption("this measurement's options are its solver's")
        return self.schema.merge(options)


MEASURES: dict[str, Measure] = {
    "convergence": Measure(convergence),
    "gossip-rounds": Measure(gossip_rounds),
    "messages": Measure(messages),
    "heterogeneous": Measure(heterogeneous),
    "trace": Measure(trace),
    "spectra": Measure(spectra, SPECTRA),
    "ring-closed-forms": Measure(ring_closed_forms, RING),
    "resistance-law": Measure(resistance_law, RESISTANCE, graph=False),
    "uncertainty": Measure(uncertainty_timing, UNCERTAINTY, graph=False),
    "variance-map": Measure(variance_map, MAP, graph=False),
    "truth-error": Measure(truth_error, graph=False),
    "robust-error": Measure(robust_error, graph=False),
    "planted-tls": Measure(planted_tls, graph=False),
    "detection": Measure(detection, graph=False),
    "mpi-step": Measure(mpi_step, MPI, graph=False, problem=False),
    "mpi-pingpong": Measure(mpi_pingpong, PINGPONG, graph=False, problem=False),
}
