"""``cg`` and ``lsqr``: scipy's Krylov methods on the normal equations and the least squares.

``cg`` is conjugate gradients on ``L x = x~ / 2`` (eq. 4) with the Jacobi (degree) preconditioner by
default (``preconditioner="none"`` for plain CG); ``L`` is singular, but CG on a consistent
right-hand side orthogonal to ``1`` stays in the range of ``L``. ``lsqr`` works on the least-squares
view ``min ||C x + y||`` (``docs/design.md``, "The views") without forming ``L``; its stopping test
``||C^T r|| <= atol ||C|| ||r||`` is set so that it implies the core's ``||2 L x - x~|| / ||x~|| <=
tol`` (with ``||C|| <= ||C||_F`` and ``||r|| <= ||y||``). Iterations needed grow like
``sqrt(lambda_max / lambda_1)``: good on expanders, slow on grids.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from relest_opt import Problem, options
from relest_opt.core.blocks import block_jacobi
from relest_opt.core.linalg import safe_norm
from relest_opt.kit import LAPLACIAN_OPTIONS, LaplacianIteration


class CG(LaplacianIteration):
    name = "cg"
    build_reads_values = False  # the preconditioner sees the matrix only
    summary = "scipy conjugate gradients on L x = x~/2, Jacobi preconditioner"
    backend = "scipy"
    accepts_anchors = True
    accepts_coupled = True  # coupled states: block Jacobi (each node's d x d block)
    schema: Mapping[str, Any] = {
        **LAPLACIAN_OPTIONS,
        "preconditioner": options.Choice(
            "jacobi",
            "'jacobi' (the degrees; coupled states: each node's d x d block) or 'none' (plain CG)",
            choices=("jacobi", "none"),
        ),
    }

    def prepare(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        L = self.system(problem).L
        if options["preconditioner"] == "none":
            return L, None
        if problem.coupled:
            return L, block_jacobi(L, problem.dim)
        return L, sp.diags_array(1.0 / L.diagonal())

    def iterate(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[np.ndarray, int, bool]:
        L, M = model
        count = [0]

        def tick(_: np.ndarray) -> None:
            count[0] += 1

        x, info = spla.cg(L, b, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iter, M=M, callback=tick)
        return x, count[0], info == 0


class LSQR(LaplacianIteration):
    name = "lsqr"
    summary = "scipy LSQR on the least-squares view min ||C x + y||"
    backend = "scipy"
    accepts_coupled = True  # the whitened block rows U_k (e_src - e_dst), Omega_k = U_k^T U_k

    def prepare(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        ls = problem.least_squares
        frobenius = float(np.sqrt(np.sum(ls.C.data**2)))
        return ls.C, -ls.y, frobenius * safe_norm(ls.y)

    def iterate(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[np.ndarray, int, bool]:
        C, rhs, bound = model
        # ||C^T r|| <= atol ||C|| ||r|| <= atol bound, and ||C^T r|| = 2 ||L x - b||.
        atol = rtol * 2.0 * safe_norm(b) / bound
        result = spla.lsqr(C, rhs, atol=atol, btol=0.0, conlim=0.0, iter_lim=max_iter, x0=x0)
        x, stop, iterations = result[0], result[1], result[2]
        return x, int(iterations), stop in (0, 1, 2, 4, 5)
