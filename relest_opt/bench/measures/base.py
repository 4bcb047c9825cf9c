"""The pieces every measurement shares: :class:`Measurement` (what a run returns),
:class:`Measure` (a measurement by name: its function, the schema of its own options, what the
run builds), the error of an iterate against x* and its rate, and the thinning of stored
curves. Measurement schemas use the core's option types (:mod:`relest_opt.core.options`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from relest_opt.core import options as opt
from relest_opt.core.errors import InvalidOption
from relest_opt.core.problem import Problem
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
    """The error of each row of ``states`` (common gauge, relative to x*'s spread); coupled
    vector states ``(T, n, d)`` against ``(n, d)``: each coordinate's mean removed."""
    if states.ndim == 3:
        centered = x_star - x_star.mean(axis=0)
        diff = states - states.mean(axis=1, keepdims=True) - centered
        return np.max(np.abs(diff), axis=(1, 2)) / np.max(np.abs(centered))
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


def thinned(size: int) -> np.ndarray:
    """Indices of at most CURVE_POINTS of ``size`` points, evenly spaced in log(step + 1),
    the first and the last kept (all of them when there are fewer)."""
    if size <= CURVE_POINTS:
        return np.arange(size)
    return np.unique(np.geomspace(1, size, CURVE_POINTS).astype(int) - 1)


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
