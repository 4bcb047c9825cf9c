"""``pinv``: the centralized solution ``x* = 1/2 L^+ x~`` of Lemma 1, eq. (5).

Forms the dense pseudo-inverse of the Laplacian with ``numpy.linalg.pinv`` (Hermitian path:
an eigendecomposition), which needs about four dense ``n x n`` arrays of memory. Sizes that
would not fit in half of the memory available are refused before any work starts; use
``sparse-direct`` for those. Build time is the pseudo-inverse, solve time the product.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt import Outcome, Problem, Solver

DENSE_COPIES = 4


class PseudoInverse(Solver):
    name = "pinv"
    summary = "dense pseudo-inverse x* = 1/2 L^+ x~ (eq. 5)"
    backend = "numpy"
    accepts_anchors = True  # anchored: the inverse of the free nodes' definite block
    accepts_coupled = True  # the block Laplacian's pseudo-inverse (n d x n d)
    build_reads_values = False

    @classmethod
    def memory_needed(cls, nodes: int, edges: int) -> int:
        """About four dense ``n x n`` float64 arrays (module text)."""
        return DENSE_COPIES * 8 * nodes**2

    def build(self, problem: Problem, options: Mapping[str, Any]) -> np.ndarray:
        n = problem.normal.L.shape[0]  # n d on coupled states
        if problem.anchored:
            return np.linalg.inv(problem.reduced.L.toarray())
        dense = problem.normal.L.toarray()
        return np.linalg.pinv(dense, hermitian=True, rtol=n * np.finfo(float).eps)

    def run(self, problem: Problem, model: np.ndarray, options: Mapping[str, Any]) -> Outcome:
        if problem.anchored:
            x = problem.complete(0.5 * (model @ problem.reduced.xt))
            return Outcome(x=x, claimed_converged=True, backend_status="computed")
        x = 0.5 * (model @ problem.normal.xt)
        if problem.coupled:
            x = x.reshape(problem.n, problem.dim)
        return Outcome(x=x, claimed_converged=True, backend_status="computed")
