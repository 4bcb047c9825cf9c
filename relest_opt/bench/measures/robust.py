"""Robust estimation against the truth (``reports/robust/``): the error of a robust estimate
relative to clean least squares, the 20% case's TLS cost from the planted inliers, and the
detection of the planted outliers.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt.bench.measures.base import Measurement, Reference
from relest_opt.bench.measures.quality import rms_error
from relest_opt.core.problem import Problem
from relest_opt.core.solve import solve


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
