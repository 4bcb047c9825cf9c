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
status is ``measured``. :data:`MEASURES` maps each name to its :class:`Measure`.

The error of an iterate is the one the paper's comparisons use:
``max_i |x_i - x*_i|`` after removing each vector's mean, over the spread
``max_i |x*_i - mean x*|`` (:func:`relative_errors`).
"""

from __future__ import annotations

import math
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


SPECTRA = opt.Schema(
    "measurement spectra",
    {"draws": opt.Count(1, "graphs drawn (seeds s .. s + draws - 1) for a random family", low=1)},
)
RING = opt.Schema(
    "measurement ring-closed-forms",
    {
        "smallest": opt.Count(3, "the smallest ring compared (up to the problem's)", low=3),
        "at": Sizes([36, 37], "ring sizes whose closed forms the table prints"),
    },
)


@dataclass(frozen=True)
class Measure:
    """A measurement by name: its function and, for one that needs no solver, the schema of
    its own options (``None``: the entry names a solver, which takes the options)."""

    function: Callable[..., Measurement]
    schema: opt.Schema | None = None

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
}
