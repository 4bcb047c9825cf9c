"""``approx-chol-cg``: CG preconditioned by the randomized approximate Cholesky factor of
``L`` from the ``approx-chol`` package (Gao, Kyng and Spielman's AC / AC(k)).

Build time is the factorization of ``L`` (``seed`` and ``split``, the AC(k) multiplicity,
are options); each CG iteration (scipy's ``cg``) applies the factor once. Near-linear time
on every graph family, expanders included.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla

from relest_opt import Problem, options
from relest_opt.kit import LAPLACIAN_OPTIONS, LaplacianIteration


class ApproxCholCG(LaplacianIteration):
    name = "approx-chol-cg"
    build_reads_values = False  # the preconditioner sees the matrix only
    coupled_by_coordinate = True  # coupled states: CG on L_b, this preconditioner per coordinate
    summary = "CG with the approx-chol approximate Cholesky preconditioner"
    requires = ("approx_chol",)
    backend = "approx-chol"
    schema: Mapping[str, Any] = {
        **LAPLACIAN_OPTIONS,
        "seed": options.Count(0, "seed of the randomized factorization"),
        "split": options.Count(
            None, "AC(k) multiplicity (None: the package's AC)", low=1, nullable=True
        ),
    }

    def prepare(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import approx_chol

        config = approx_chol.Config(seed=options["seed"], split=options["split"])
        return problem.normal.L, approx_chol.factorize(problem.normal.L, config=config)

    def inverse(self, model: Any) -> Any:
        return model[1].matvec  # the factor's solve: the preconditioner CG applies

    def iterate(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[np.ndarray, int, bool]:
        L, factor = model
        count = [0]

        def tick(_: np.ndarray) -> None:
            count[0] += 1

        x, info = spla.cg(
            L, b, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iter, M=factor, callback=tick
        )
        return x, count[0], info == 0
