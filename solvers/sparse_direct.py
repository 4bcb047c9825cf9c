"""``sparse-direct``: the normal equations ``2 L x = x~`` (eq. 4) by a grounded sparse LU.

One node (the one of largest degree) is grounded, the rest of ``L`` is factorized by SuperLU
(scipy) with a symmetric minimum-degree ordering, and the solution is shifted to zero mean:
the minimum-norm solution of Lemma 1, without forming ``L^+``. Build time is the
factorization, solve time the triangular solves.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from relest_opt import Outcome, Problem, Solver
from relest_opt.core.blocks import BlockGroundedFactorization
from relest_opt.core.linalg import GroundedFactorization, spd_lu


class SparseDirect(Solver):
    name = "sparse-direct"
    summary = "grounded sparse LU of L (SuperLU), minimum-norm gauge"
    backend = "scipy"
    accepts_anchors = True  # anchored: the free nodes' definite system, factorized as is
    reference = True  # exact: the conformance kit's reference
    build_reads_values = False  # one factorization for every coordinate of a vector problem
    accepts_coupled = True  # the block Laplacian, one node's d rows grounded

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        if problem.anchored:
            return spd_lu(problem.reduced.L)
        if problem.coupled:
            return BlockGroundedFactorization(problem.normal.L, problem.dim)
        return GroundedFactorization(problem.normal.L)

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        if problem.anchored:
            x = problem.complete(model.solve(0.5 * problem.reduced.xt))
            nnz = int(model.L.nnz + model.U.nnz)
            return Outcome(
                x=x, claimed_converged=True, backend_status="factorized", info={"factor_nnz": nnz}
            )
        x = model.solve(0.5 * problem.normal.xt)
        if problem.coupled:
            x = x.reshape(problem.n, problem.dim)
        return Outcome(
            x=x,
            claimed_converged=True,
            backend_status="factorized",
            info={
                "factor_nnz": model.factor_nnz,
                "ground": int(model.ground_nodes[0]) if problem.coupled else model.ground,
            },
            preconditioner=model.solve,  # exact: the core's certificate needs one step
        )
