"""``apxchol-pcg``: the ``apxchol`` package's approximate Cholesky factor and its compiled
preconditioned CG on ``L x = x~ / 2`` (eq. 4).

``L`` is symmetric, so its CSR arrays are its CSC arrays: the factorization gets them without
the conversion ``apxchol`` would otherwise make. ``keep_factor=False`` (the package's own
choice for one-shot solves) skips the factor export copy. Build time is the factorization,
solve time the PCG loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp

from relest_opt import Problem
from relest_opt import options as check
from relest_opt.iterative import ITERATIVE_DEFAULTS, LaplacianIteration


class ApxcholPCG(LaplacianIteration):
    name = "apxchol-pcg"
    summary = "apxchol approximate Cholesky + compiled PCG"
    requires = ("apxchol",)
    backend = "apxchol"
    defaults: Mapping[str, Any] = {**ITERATIVE_DEFAULTS, "seed": 42}

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        options = super().validate(problem, options)
        options["seed"] = check.count(self.name, "seed", options["seed"])
        return options

    def prepare(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import apxchol

        L = problem.normal.L
        csc = sp.csc_matrix((L.data, L.indices, L.indptr), shape=L.shape)  # = L, as L = L^T
        return apxchol.factorize(csc, seed=options["seed"], keep_factor=False)

    def iterate(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[np.ndarray, int, bool]:
        result = model.solve(b, rtol=rtol, maxiter=max_iter, x0=x0)
        return result.x, result.iters, result.converged
