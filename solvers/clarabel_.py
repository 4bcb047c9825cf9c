"""``clarabel``: the QP view solved through Clarabel's native Python API.

``min 1/2 x^T P x + q^T x`` subject to ``1^T x = 0`` (one zero cone: the gauge row, so x is the
minimum-norm optimum), with ``P`` as its upper triangle in CSC form. Clarabel's tolerances are
options (``tol_gap_abs``, ``tol_gap_rel``, ``tol_feas``, ``max_iter``; unset means
Clarabel's default). The one setting changed is ``verbose``, off unless asked for (Clarabel
prints a log by default). Build time is the solver construction (equilibration and KKT
set-up), solve time ``solve()``. Warm start: not supported by this interface.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt import InvalidOption, Outcome, Problem, Solver, options
from relest_opt.kit import TOL_OPTION

TOLERANCES = ("tol_gap_abs", "tol_gap_rel", "tol_feas")


class Clarabel(Solver):
    name = "clarabel"
    summary = "Clarabel interior-point QP, native API"
    requires = ("clarabel",)
    backend = "clarabel"
    schema: Mapping[str, Any] = {
        **{key: options.Positive(None, f"Clarabel's {key}", nullable=True) for key in TOLERANCES},
        "max_iter": options.Count(None, "Clarabel's iteration limit", nullable=True),
        "verbose": options.Flag(False, "Clarabel's log"),
        "tol": TOL_OPTION,
    }

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = options["verbose"]
        for key in (*TOLERANCES, "max_iter"):
            if options[key] is not None:
                if not hasattr(settings, key):
                    raise InvalidOption(f"clarabel {clarabel.__version__} has no setting {key}")
                setattr(settings, key, options[key])
        qp = problem.quadratic
        return clarabel.DefaultSolver(
            qp.P_upper,
            np.asarray(qp.q),
            qp.gauge_row,
            np.zeros(1),
            [clarabel.ZeroConeT(1)],
            settings,
        )

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        result = model.solve()
        status = str(result.status)
        solved = status.endswith("Solved") and "Almost" not in status
        return Outcome(
            x=np.asarray(result.x),
            claimed_converged=solved,
            backend_status=status,
            iterations=int(result.iterations),
            message="" if solved else f"Clarabel status {status}",
        )
