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

Coupled vector states (a ``d x d`` information per measurement, ``problem.coupled``): the
block system ``L_b x = x~ / 2`` on the flat ``x`` (:mod:`relest_opt.core.blocks`), each
coordinate's mean removed, ``x`` returned as ``(n, d)``. A subclass whose ``prepare`` reads
a matrix the kit can hand it (``cg``'s block Jacobi, ``lsqr``'s least-squares view) declares
``accepts_coupled``. One whose preconditioner is built for a scalar Laplacian declares
``coupled_by_coordinate`` instead: the kit prepares it for ``problem.surrogate`` (weights
``tr(Omega_k) / d``, whose ``L_s (x) I`` brackets ``L_b`` within the informations'
eigenvalue ratios) and runs scipy's CG on ``L_b`` with that preconditioner applied to each
coordinate (:class:`ByCoordinate`).
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from relest_opt.core import options
from relest_opt.core.blocks import centered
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


@dataclass(frozen=True)
class ByCoordinate:
    """A coupled problem's model for a scalar preconditioner: ``L_b`` and the scalar
    preconditioner's apply, used on each of the ``d`` coordinates of a flat vector."""

    L: sp.csr_array
    scalar: Callable[[np.ndarray], np.ndarray]
    dim: int

    def apply(self, v: np.ndarray) -> np.ndarray:
        """``(P M P (x) I) v``: each coordinate's mean removed before and after the scalar
        preconditioner ``M`` (symmetric positive definite on the range of ``L_b``, as CG
        needs, whatever ``M`` does to the constants: a V-cycle's coarsest solve may amplify
        them)."""
        shaped = v.reshape(-1, self.dim)
        out = np.empty_like(shaped)
        for k in range(self.dim):  # d = 2 or 3 applications of the scalar preconditioner
            column = shaped[:, k] - shaped[:, k].mean()
            out[:, k] = self.scalar(column)
        out -= out.mean(axis=0)
        return out.reshape(v.shape)


class LaplacianIteration(Solver):
    """Solve ``L x = x~ / 2`` iteratively to the core's residual tolerance.

    Options: ``tol`` (relative residual, default 1e-8), ``max_iter`` (per backend call),
    ``refinements`` (extra calls allowed when the true residual misses ``tol``), and those a
    subclass adds to ``schema``.
    """

    schema: ClassVar[Mapping[str, Option]] = LAPLACIAN_OPTIONS
    coupled_by_coordinate: ClassVar[bool] = False  # module text: a scalar preconditioner

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("coupled_by_coordinate"):
            cls.accepts_coupled = True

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
        if problem.coupled and self.coupled_by_coordinate:
            scalar = self.inverse(self.prepare(problem.surrogate, options))
            if scalar is None:
                raise TypeError(f"{self.name}: coupled_by_coordinate needs inverse(model)")
            return ByCoordinate(problem.normal.L, scalar, problem.dim)
        return self.prepare(problem, options)

    def _call(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[Any, ...]:
        """:meth:`iterate`, or for a :class:`ByCoordinate` model scipy's CG on ``L_b`` with
        the scalar preconditioner on each coordinate."""
        if not isinstance(model, ByCoordinate):
            return self.iterate(model, b, x0, rtol, max_iter)
        count = [0]

        def tick(_: np.ndarray) -> None:
            count[0] += 1

        M = spla.LinearOperator(model.L.shape, matvec=model.apply, dtype=float)
        x, info = spla.cg(
            model.L, b, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iter, M=M, callback=tick
        )
        return x, count[0], info == 0

    def inverse(self, model: Any) -> Callable[[np.ndarray], np.ndarray] | None:
        """``v -> ~L^+ v`` from what :meth:`prepare` built (the preconditioner), handed to the
        core in ``Outcome.preconditioner`` for the correction steps of its error bound; None
        (the default) when the method has no good one."""
        return None

    def _inverse(self, model: Any) -> Callable[[np.ndarray], np.ndarray] | None:
        return model.apply if isinstance(model, ByCoordinate) else self.inverse(model)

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
        d = problem.dim if problem.coupled else 0  # coupled: the flat block system
        if not problem.anchored:  # x~ sums to 0 up to rounding; L x = b needs it exactly
            b = centered(b, d) if d else b - b.mean()
        if not np.any(b):  # every measurement 0: x = 0 is the minimum-norm solution
            zero = np.zeros(L.shape[0])
            return Outcome(
                x=problem.complete(zero)
                if problem.anchored
                else (zero.reshape(problem.n, d) if d else zero),
                claimed_converged=True,
                iterations=0,
                backend_status="zero right-hand side",
            )
        scale = safe_norm(b)
        tol, max_iter = options["tol"], iteration_cap(options["max_iter"], L.shape[0])
        if x is not None:  # the unknowns L x = b is in: the free nodes' on an anchored problem
            x = np.asarray(x, dtype=float)[problem.free_index] if problem.anchored else x
            x = x.reshape(-1) if d else x
        total, claimed = 0, False
        target, residual = tol, float("inf")
        reason = ""
        for _ in range(options["refinements"] + 1):
            x, used, claimed, *why = self._call(model, b, x, target, max_iter)
            reason = why[0] if why else ""
            total += used
            residual = safe_norm(L @ x - b) / scale
            if not claimed or residual <= tol or not np.isfinite(residual):
                break
            target = target * 0.5 * tol / residual  # the backend's estimate drifted: aim lower
        if problem.anchored:
            x = problem.complete(x)
        else:
            x = centered(x, d).reshape(problem.n, d) if d else x - x.mean()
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
            preconditioner=None if problem.anchored else self._inverse(model),
        )
