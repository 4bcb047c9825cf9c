"""``pinv``: the centralized solution ``x* = 1/2 L^+ x~`` of Lemma 1, eq. (5).

Forms the dense pseudo-inverse of the Laplacian with ``numpy.linalg.pinv`` (Hermitian path:
an eigendecomposition), which needs about four dense ``n x n`` arrays of memory. Sizes that
would not fit in half of the memory available are refused before any work starts; use
``sparse-direct`` for those. Build time is the pseudo-inverse, solve time the product.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt import InvalidProblem, Outcome, Problem, Solver

DENSE_COPIES = 4
MEMORY_FRACTION = 0.5


def available_memory() -> int:
    """Bytes of memory available now (``MemAvailable``), or physical memory if unknown."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


class PseudoInverse(Solver):
    name = "pinv"
    summary = "dense pseudo-inverse x* = 1/2 L^+ x~ (eq. 5)"
    backend = "numpy"
    accepts_anchors = True  # anchored: the inverse of the free nodes' definite block
    build_reads_values = False

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        need = DENSE_COPIES * 8 * problem.n**2
        have = available_memory()
        if need > MEMORY_FRACTION * have:
            raise InvalidProblem(
                f"pinv on {problem.n} nodes needs about {need / 2**30:.1f} GiB for dense "
                f"n x n arrays, more than half of the {have / 2**30:.1f} GiB available; use "
                "the 'sparse-direct' solver, which gives the same minimum-norm solution"
            )
        return options

    def build(self, problem: Problem, options: Mapping[str, Any]) -> np.ndarray:
        n = problem.n
        if problem.anchored:
            return np.linalg.inv(problem.reduced.L.toarray())
        dense = problem.normal.L.toarray()
        return np.linalg.pinv(dense, hermitian=True, rtol=n * np.finfo(float).eps)

    def run(self, problem: Problem, model: np.ndarray, options: Mapping[str, Any]) -> Outcome:
        if problem.anchored:
            x = problem.complete(0.5 * (model @ problem.reduced.xt))
            return Outcome(x=x, claimed_converged=True, backend_status="computed")
        x = 0.5 * (model @ problem.normal.xt)
        return Outcome(x=x, claimed_converged=True, backend_status="computed")
