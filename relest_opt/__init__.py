"""relest-opt: estimation from relative measurements on networks.

The least-squares problem of Fabris, Michieletto and Cenedese ("On the Distributed Estimation
from Relative Measurements: a Graph-Based Convergence Analysis") expressed once, solved by
centralized and distributed solvers behind one interface, and compared in a common gauge.

>>> import relest_opt as ro
>>> prob = ro.Problem.simulate(ro.graphs.ring(36), seed=0)
>>> sol = ro.solve(prob, "sigma-eta", eta="optimal", max_iter=5000)
>>> ro.agreement(prob, ro.solve(prob, "pinv"), sol).agree
True

The package is built in wings (``docs/design.md``): :mod:`relest_opt.core` (problem, views,
solver interface, registry, options, agreement, spectral), :mod:`relest_opt.graphs` (graph
families), :mod:`relest_opt.kit` (bases and checks for solver authors),
:mod:`relest_opt.quality` (uncertainty, diagnostics), :mod:`relest_opt.bench` (the benchmark
lab), :mod:`relest_opt.reports` (report writers) and :mod:`relest_opt.cli`; the built-in
solvers are :mod:`relest_opt.solvers`.

The names below load on first use (as scipy's and networkx's do), so ``import relest_opt``
costs nothing until a name is used and ``relest-opt --help`` imports no numerical library.
"""

from __future__ import annotations

import importlib
from typing import Any

from relest_opt import _moved

__version__ = "0.1.0"

# public name -> the module that holds it
_PUBLIC = {
    "DEFAULT_RESIDUAL_TOL": "relest_opt.core.interface",
    "Agreement": "relest_opt.core.agreement",
    "Diagnosis": "relest_opt.quality.diagnostics",
    "ErrorBound": "relest_opt.core.certify",
    "Hodge": "relest_opt.quality.diagnostics",
    "InvalidOption": "relest_opt.core.errors",
    "InvalidProblem": "relest_opt.core.errors",
    "Outcome": "relest_opt.core.interface",
    "PrecisionWarning": "relest_opt.core.errors",
    "Problem": "relest_opt.core.problem",
    "RelestError": "relest_opt.core.errors",
    "RelestWarning": "relest_opt.core.errors",
    "Solution": "relest_opt.core.interface",
    "Solver": "relest_opt.core.interface",
    "SolverFailed": "relest_opt.core.errors",
    "SolverUnavailable": "relest_opt.core.errors",
    "SpectralBounds": "relest_opt.core.spectral",
    "SpectralSummary": "relest_opt.core.spectral",
    "Status": "relest_opt.core.interface",
    "Stream": "relest_opt.stream",
    "Trace": "relest_opt.core.interface",
    "Uncertainty": "relest_opt.quality.uncertainty",
    "UnknownSolver": "relest_opt.core.errors",
    "agreement": "relest_opt.core.agreement",
    "available_solvers": "relest_opt.core.registry",
    "covariance": "relest_opt.quality.uncertainty",
    "diagnose": "relest_opt.quality.diagnostics",
    "effective_resistance": "relest_opt.quality.uncertainty",
    "error_bound": "relest_opt.core.certify",
    "get_solver": "relest_opt.core.registry",
    "hodge_decomposition": "relest_opt.quality.diagnostics",
    "refresh_registry": "relest_opt.core.registry",
    "registry": "relest_opt.core.registry",
    "pose_graph": "relest_opt.posegraph",
    "ring_closed_form": "relest_opt.core.spectral",
    "solve": "relest_opt.core.solve",
    "spectral_bounds": "relest_opt.core.spectral",
    "spectral_summary": "relest_opt.core.spectral",
    "uncertainty": "relest_opt.quality.uncertainty",
}
# public names that are modules
_MODULES = {
    "errors": "relest_opt.core.errors",
    "graphs": "relest_opt.graphs",
    "noise": "relest_opt.core.noise",
    "options": "relest_opt.core.options",
    "posegraph": "relest_opt.posegraph",
}
_WINGS = (
    "bench",
    "cli",
    "core",
    "datasets",
    "kit",
    "parallel",
    "quality",
    "reports",
    "solvers",
    "testing",
)

__all__ = sorted({*_PUBLIC, *_MODULES})
_moved.install()


def __getattr__(name: str) -> Any:
    """A public name, a wing or a module that moved (``ro.spectral``, ``ro.topologies``),
    imported on first use and kept."""
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
    elif name in _MODULES:
        value = importlib.import_module(_MODULES[name])
    elif name in _WINGS or f"relest_opt.{name}" in _moved.MOVED:
        value = importlib.import_module(f"relest_opt.{name}")
    else:
        raise AttributeError(f"module 'relest_opt' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, *_WINGS})
