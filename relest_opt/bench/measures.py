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
returns a :class:`Measurement`. The error of an iterate is the one the paper's comparisons use:
``max_i |x_i - x*_i|`` after removing each vector's mean, over the spread
``max_i |x*_i - mean x*|`` (:func:`relative_errors`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from relest_opt.core.agreement import agreement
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


@dataclass
class Measurement:
    """One measured run: the solution the record describes, what the report reads (stored in
    the record's ``info`` beside the solution's own), and the agreement fields when the
    measurement checked the estimate itself (against another problem's optimum)."""

    solution: Solution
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


MEASURES: dict[str, Callable[..., Measurement]] = {
    "convergence": convergence,
    "gossip-rounds": gossip_rounds,
    "messages": messages,
    "heterogeneous": heterogeneous,
}
