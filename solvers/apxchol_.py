"""``apxchol-pcg``: the ``apxchol`` package's approximate Cholesky factor and its compiled
preconditioned CG on ``L x = x~ / 2`` (eq. 4).

``L`` is symmetric, so its CSR arrays are its CSC arrays: the factorization gets them without
the conversion ``apxchol`` would otherwise make. ``keep_factor=False`` (the package's own
choice for one-shot solves) skips the factor export copy. ``exact_clique_max_degree`` (an
option of the package's core) is 2 here: eliminating degree-<=2 vertices exactly, measured
interleaved at 10^6 nodes, cut build + solve by 13% on a 1000 x 1000 grid (1.94 against
2.22 s, median of 5) and 6% on a random 4-regular graph (6.36 against 6.74 s) against the
package default, at the same residual. Build time is the factorization, solve time the PCG
loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp

from relest_opt import Problem, options
from relest_opt.kit import LAPLACIAN_OPTIONS, LaplacianIteration


class ApxcholPCG(LaplacianIteration):
    name = "apxchol-pcg"
    build_reads_values = False  # the preconditioner sees the matrix only
    coupled_by_coordinate = True  # coupled states: CG on L_b, this preconditioner per coordinate
    summary = "apxchol approximate Cholesky + compiled PCG"
    requires = ("apxchol",)
    backend = "apxchol"
    schema: Mapping[str, Any] = {
        **LAPLACIAN_OPTIONS,
        "seed": options.Count(42, "seed of the randomized factorization"),
        "exact_clique_max_degree": options.Count(
            2, "vertices of at most this degree are eliminated exactly"
        ),
    }

    def prepare(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import apxchol

        L = problem.normal.L
        csc = sp.csc_matrix((L.data, L.indices, L.indptr), shape=L.shape)  # = L, as L = L^T
        return apxchol.factorize(
            csc,
            seed=options["seed"],
            keep_factor=False,
            exact_clique_max_degree=options["exact_clique_max_degree"],
        )

    def inverse(self, model: Any) -> Any:
        return model.apply  # the factor's preconditioner apply

    def iterate(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[np.ndarray, int, bool]:
        result = model.solve(b, rtol=rtol, maxiter=max_iter, x0=x0)
        return result.x, result.iters, result.converged
