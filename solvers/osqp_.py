"""``osqp``: the QP view solved through OSQP's native Python API (ADMM).

``min 1/2 x^T P x + q^T x`` subject to ``0 <= 1^T x <= 0`` (the gauge row, so x is the
minimum-norm optimum), with ``P`` as its upper triangle in CSC form. OSQP's main settings are
options (``eps_abs``, ``eps_rel``, ``max_iter``, ``polishing``; unset means OSQP's default,
e.g. ``eps_abs = eps_rel = 1e-3`` in OSQP 1.x, which rarely meets the core's residual
tolerance: such runs are reported ``inaccurate``, as they are). The one setting changed is
``verbose``, off unless asked for; ``solve`` is called with ``raise_error=False`` so that
a failure comes back as OSQP's status. Build time is ``setup`` (scaling and the KKT
factorization), solve time ``solve()``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from relest_opt import Outcome, Problem, Solver, options
from relest_opt.kit import TOL_OPTION


def _csc32(matrix: sp.sparray) -> sp.csc_matrix:
    """OSQP's C core takes CSC matrices with 32-bit indices (spmatrix, not sparray)."""
    csc = sp.csc_matrix(matrix)
    csc.indices = csc.indices.astype(np.int32)
    csc.indptr = csc.indptr.astype(np.int32)
    return csc


class OSQP(Solver):
    name = "osqp"
    summary = "OSQP ADMM QP, native API"
    requires = ("osqp",)
    backend = "osqp"
    schema: Mapping[str, Any] = {
        "eps_abs": options.Positive(None, "OSQP's absolute tolerance", nullable=True),
        "eps_rel": options.Positive(None, "OSQP's relative tolerance", nullable=True),
        "max_iter": options.Count(None, "OSQP's iteration limit", low=1, nullable=True),
        "polishing": options.Flag(None, "OSQP's solution polishing", nullable=True),
        "verbose": options.Flag(False, "OSQP's log", nullable=True),
        "tol": TOL_OPTION,
    }
    tight_options: ClassVar[Mapping[str, Any]] = {
        "eps_abs": 1e-10,
        "eps_rel": 1e-10,
        "polishing": True,
    }

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import osqp

        settings = {
            key: options[key]
            for key in ("eps_abs", "eps_rel", "max_iter", "polishing", "verbose")
            if options[key] is not None
        }
        qp = problem.quadratic
        solver = osqp.OSQP()
        solver.setup(
            _csc32(qp.P_upper),
            np.asarray(qp.q),
            _csc32(qp.gauge_row),
            np.zeros(1),
            np.zeros(1),
            **settings,
        )
        return solver

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        result = model.solve(raise_error=False)  # a failure is a status, judged by the core
        status = str(result.info.status)
        solved = status == "solved"
        return Outcome(
            x=np.asarray(result.x),
            claimed_converged=solved,
            backend_status=status,
            iterations=int(result.info.iter),
            message="" if solved else f"OSQP status {status}",
        )
