"""A base class for solvers that iterate on the normal equations ``L x = x~ / 2`` (eq. 4).

Preconditioned conjugate gradients and its relatives (multigrid, approximate Cholesky) share
everything but the method: the right-hand side, the stopping rule, the gauge and the report.
A subclass writes :meth:`LaplacianIteration.prepare` (build time: a preconditioner, a
hierarchy, a factor) and :meth:`LaplacianIteration.iterate` (one call of the backend).

Stopping rule: the backend is asked for the relative residual ``tol`` of ``L x = b``, which is
the core's ``||2 L x - x~|| / ||x~||``. Backends measure their residual by recurrence, which
can drift from the true one; so the true residual is computed after the call (one mat-vec)
and, if it misses ``tol``, the backend is called again from the current ``x`` with the target
scaled by the miss (at most ``refinements`` times). The core then checks the residual itself.

Gauge: ``L`` is singular and every solution is ``x + c 1``; the result is shifted to mean 0,
the minimum-norm solution of Lemma 1. On an anchored problem (subclasses that set
``accepts_anchors`` and prepare for :meth:`LaplacianIteration.system`) the free nodes'
definite system is solved instead and the anchors keep their values.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np

from relest_opt.core import options
from relest_opt.core.interface import TOL_OPTION, Outcome, Solver
from relest_opt.core.iteration import iteration_cap
from relest_opt.core.linalg import safe_norm
from relest_opt.core.options import Option
from relest_opt.core.problem import Problem

LAPLACIAN_OPTIONS: Mapping[str, Option] = {
    "tol": TOL_OPTION,
    "max_iter": options.Count(
        "auto",
        "iterations per backend call ('auto': max(2000, 20 sqrt(n)), enough for Jacobi CG on "
        "2-D meshes, whose iterations grow like sqrt(n))",
        low=1,
        words=("auto",),
    ),
    "refinements": options.Count(3, "extra backend calls when the true residual misses tol"),
}


class LaplacianIteration(Solver):
    """Solve ``L x = x~ / 2`` iteratively to the core's residual tolerance.

    Options: ``tol`` (relative residual, default 1e-8), ``max_iter`` (per backend call),
    ``refinements`` (extra calls allowed when the true residual misses ``tol``), and those a
    subclass adds to ``schema``.
    """

    schema: ClassVar[Mapping[str, Option]] = LAPLACIAN_OPTIONS

    @abc.abstractmethod
    def prepare(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        """Build time: whatever :meth:`iterate` needs (preconditioner, hierarchy, factor)."""

    @abc.abstractmethod
    def iterate(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[np.ndarray, int, bool]:
        """One backend call on ``L x = b`` from ``x0`` (None: zeros) to relative residual
        ``rtol``: ``(x, iterations, the backend says it converged)``, optionally with a fourth
        item, the backend's own reason for stopping early (shown as the backend status)."""

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        return self.prepare(problem, options)

    def inverse(self, model: Any) -> Callable[[np.ndarray], np.ndarray] | None:
        """``v -> ~L^+ v`` from what :meth:`prepare` built (the preconditioner), handed to the
        core in ``Outcome.preconditioner`` for the correction steps of its error bound; None
        (the default) when the method has no good one."""
        return None

    @staticmethod
    def system(problem: Problem) -> Any:
        """The equations a subclass prepares for: ``problem.normal`` (``L x = x~ / 2``), or
        ``problem.reduced`` on an anchored problem (for subclasses with ``accepts_anchors``:
        the free nodes' definite system)."""
        return problem.reduced if problem.anchored else problem.normal

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        return self.resume(problem, model, options, None)

    def resume(
        self,
        problem: Problem,
        model: Any,
        options: Mapping[str, Any],
        x: np.ndarray | None,
    ) -> Outcome:
        """:meth:`run` from the estimate ``x`` (an Outcome's, of every node; None: from 0),
        to ``options["tol"]``: ``auto``'s continuation to a tolerance the core's error bound
        certifies (``Solver.tighten``). The iterations counted are this call's."""
        system = self.system(problem)
        L = system.L
        b = 0.5 * system.xt
        if not problem.anchored:
            b = b - b.mean()  # x~ sums to 0 up to rounding; L x = b needs it exactly
        if not np.any(b):  # every measurement 0: x = 0 is the minimum-norm solution
            return Outcome(
                x=problem.complete(np.zeros(L.shape[0]))
                if problem.anchored
                else np.zeros(L.shape[0]),
                claimed_converged=True,
                iterations=0,
                backend_status="zero right-hand side",
            )
        scale = safe_norm(b)
        tol, max_iter = options["tol"], iteration_cap(options["max_iter"], L.shape[0])
        if x is not None:  # the unknowns L x = b is in: the free nodes' on an anchored problem
            x = np.asarray(x, dtype=float)[problem.free_index] if problem.anchored else x
        total, claimed = 0, False
        target, residual = tol, float("inf")
        reason = ""
        for _ in range(options["refinements"] + 1):
            x, used, claimed, *why = self.iterate(model, b, x, target, max_iter)
            reason = why[0] if why else ""
            total += used
            residual = safe_norm(L @ x - b) / scale
            if not claimed or residual <= tol or not np.isfinite(residual):
                break
            target = target * 0.5 * tol / residual  # the backend's estimate drifted: aim lower
        x = problem.complete(x) if problem.anchored else x - x.mean()
        met = claimed and residual <= tol
        return Outcome(
            x=x,
            claimed_converged=claimed,
            iterations=total,
            backend_status="converged"
            if met
            else (reason or ("stopped" if claimed else "iteration limit")),
            message=""
            if met
            else f"residual {residual:.2e} after {total} iterations"
            + (f"; {reason}" if reason else ""),
            info={"true_residual": residual},
            preconditioner=None if problem.anchored else self.inverse(model),
        )
