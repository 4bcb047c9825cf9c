"""How close ``converged`` is proven (``reports/certify/``): the core's error bound of a run
beside its true error, and what the check cost beside the solve."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt.bench.measures.base import Measurement, Reference, relative_errors
from relest_opt.core.problem import Problem
from relest_opt.core.solve import solve


def certificate(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """One solve of a fresh copy of ``problem`` (nothing derived yet: the check's first cost,
    its spanning tree, is counted, as a user's first solve pays it), its certificate
    (``Solution.info["certificate"]``: the bound, its estimate and round-off parts, the
    correction steps) and its true error in the certified norm against x* (the task's
    reference, a 1e-14 solve), with the check's seconds beside the build's and the solve's."""
    fresh = Problem.from_arrays(
        problem.src, problem.dst, problem.values, problem.weights, n=problem.n
    )
    sol = solve(fresh, solver, **options)
    exact = reference()
    error = float(relative_errors(sol.x[None, :], exact)[0]) if np.all(np.isfinite(sol.x)) else None
    found = dict(sol.info.get("certificate") or {})
    info = {
        "bound": sol.error_bound,
        "estimate": found.get("estimate"),
        "rounding": found.get("rounding"),
        "steps": found.get("steps"),
        "source": found.get("source"),
        "true_error": error,
        "check_time": sol.info.get("check_time"),
        "tightened": "tightened" in sol.info,
    }
    return Measurement(sol, info)
