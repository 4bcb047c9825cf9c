"""relest-opt: estimation from relative measurements on networks.

The least-squares problem of Fabris, Michieletto and Cenedese ("On the Distributed Estimation
from Relative Measurements: a Graph-Based Convergence Analysis") expressed once, solved by
centralized and distributed solvers behind one interface, and compared in a common gauge.

>>> import relest_opt as ro
>>> prob = ro.Problem.simulate(ro.topologies.ring(36), seed=0)
>>> sol = ro.solve(prob, "sigma-eta", eta="optimal", max_iter=5000)
>>> ro.agreement(prob, ro.solve(prob, "pinv"), sol).agree
True

The package is built in wings (``docs/design.md``): :mod:`relest_opt.core` (problem, views,
solver interface, registry, options, agreement, spectral), :mod:`relest_opt.graphs` (graph
families), :mod:`relest_opt.kit` (bases and checks for solver authors),
:mod:`relest_opt.bench` (the benchmark lab), :mod:`relest_opt.reports` (report writers) and
:mod:`relest_opt.cli`; the built-in solvers are :mod:`relest_opt.solvers`.
"""

import importlib

from relest_opt import _moved, graphs
from relest_opt.core import errors, noise, options
from relest_opt.core.agreement import Agreement, agreement
from relest_opt.core.certify import ErrorBound, error_bound
from relest_opt.core.errors import (
    InvalidOption,
    InvalidProblem,
    PrecisionWarning,
    RelestError,
    RelestWarning,
    SolverFailed,
    SolverUnavailable,
    UnknownSolver,
)
from relest_opt.core.problem import Problem
from relest_opt.core.registry import available_solvers, get_solver, refresh_registry, registry
from relest_opt.core.solve import solve
from relest_opt.core.solver import DEFAULT_RESIDUAL_TOL, Outcome, Solution, Solver, Status, Trace
from relest_opt.core.spectral import (
    SpectralBounds,
    SpectralSummary,
    ring_closed_form,
    spectral_bounds,
    spectral_summary,
)
from relest_opt.quality.diagnostics import Diagnosis, Hodge, diagnose, hodge_decomposition
from relest_opt.quality.uncertainty import (
    Uncertainty,
    covariance,
    effective_resistance,
    uncertainty,
)

topologies = graphs  # the name the first version used, kept
_moved.install()


def __getattr__(name: str) -> object:
    """``ro.spectral``, ``ro.testing``, ...: the modules that moved, loaded on first use."""
    if f"relest_opt.{name}" in _moved.MOVED:
        return importlib.import_module(f"relest_opt.{name}")
    raise AttributeError(f"module 'relest_opt' has no attribute {name!r}")


__version__ = "0.1.0"

__all__ = [
    "DEFAULT_RESIDUAL_TOL",
    "Agreement",
    "Diagnosis",
    "ErrorBound",
    "Hodge",
    "InvalidOption",
    "InvalidProblem",
    "Outcome",
    "PrecisionWarning",
    "Problem",
    "RelestError",
    "RelestWarning",
    "Solution",
    "Solver",
    "SolverFailed",
    "SolverUnavailable",
    "SpectralBounds",
    "SpectralSummary",
    "Status",
    "Trace",
    "Uncertainty",
    "UnknownSolver",
    "agreement",
    "available_solvers",
    "covariance",
    "diagnose",
    "effective_resistance",
    "error_bound",
    "errors",
    "get_solver",
    "graphs",
    "hodge_decomposition",
    "noise",
    "options",
    "refresh_registry",
    "registry",
    "ring_closed_form",
    "solve",
    "spectral_bounds",
    "spectral_summary",
    "topologies",
    "uncertainty",
]
