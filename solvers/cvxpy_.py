"""``cvxpy-clarabel``, ``cvxpy-osqp``, ``cvxpy-scs``: the problem written once in cvxpy.

Two formulations, selected by the ``formulation`` option:

- ``"quad_form"`` (default): ``1/2 x^T P x + q^T x + const`` over the QP view, with ``P``
  wrapped in ``cvxpy.psd_wrap`` (it is PSD by construction, and cvxpy's own check would
  factorize a singular matrix);
- ``"sum_squares"``: ``1/2 ||C x + y||^2`` over the sparse least-squares view.

Measured on random 4-regular graphs (relest_opt benchmarks), ``quad_form`` canonicalizes
about 5x faster and solves faster with every backend, hence the default. Both add the gauge
constraint ``sum(x) == 0``, so x is the minimum-norm optimum.

``loss="huber"`` (with ``scale`` c, :mod:`relest_opt.core.robust`) solves the convex robust
problem ``min sum_k rho_c(r_k)`` instead, written with cvxpy's ``huber`` atom
(``huber(r, c) = 2 rho_c(r)``) over the least-squares view: with Clarabel, the exact
reference of ``irls``. The other losses are not convex, and cvxpy refuses them.

Coupled vector states (a ``d x d`` information per measurement): the same two formulations
over the flat block views (``P = 2 L_b``; the whitened block rows), with the gauge rows
``(1^T (x) I_d) x == 0`` (or the anchors' ``d`` rows each) as constraints.

Build time is cvxpy's canonicalization (``get_problem_data``), solve time the backend call
and the unpacking of its result. ``solver_options`` go to the backend unchanged; nothing else
is set, so each backend runs at its own default tolerances. ``tol`` is the residual the core
requires before it calls the run converged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from relest_opt import Outcome, Problem, Solver, options
from relest_opt.core.blocks import block_rows
from relest_opt.core.robust import loss_options
from relest_opt.kit import TOL_OPTION

FORMULATIONS = ("quad_form", "sum_squares")


@dataclass
class Compiled:
    problem: Any
    variable: Any
    data: Any
    chain: Any
    inverse: Any


class _Cvxpy(Solver):
    requires = ("cvxpy",)
    backend = "cvxpy"
    accepts_anchors = True  # anchored: equality constraints x[A] == a replace sum(x) == 0
    accepts_coupled = True  # the flat block views, gauge rows (1^T (x) I_d) x == 0
    cvxpy_solver: ClassVar[str]
    schema: Mapping[str, Any] = {
        "formulation": options.Choice("quad_form", "the cvxpy model", choices=FORMULATIONS),
        "solver_options": options.Backend(None, "passed to the backend unchanged"),
        **loss_options("l2", ("l2", "huber")),
        "tol": TOL_OPTION,
    }

    @classmethod
    def unavailable_reason(cls) -> str | None:
        reason = super().unavailable_reason()
        if reason:
            return reason
        import cvxpy

        if cls.cvxpy_solver not in cvxpy.installed_solvers():
            return f"cvxpy has no {cls.cvxpy_solver} solver installed"
        return None

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Compiled:
        import cvxpy as cp

        coupled = problem.coupled
        x = cp.Variable(problem.n * problem.dim if coupled else problem.n)
        if options["loss"] == "huber":
            ls = problem.least_squares
            objective = 0.5 * cp.sum(cp.huber(ls.C @ x + ls.y, float(options["scale"])))
        elif options["formulation"] == "quad_form":
            qp = problem.quadratic
            objective = 0.5 * cp.quad_form(x, cp.psd_wrap(qp.P)) + qp.q @ x + qp.const
        else:
            ls = problem.least_squares
            objective = 0.5 * cp.sum_squares(ls.C @ x + ls.y)
        if problem.anchored and coupled:
            rows = block_rows(problem.anchor_index, problem.dim)
            constraints = [x[rows] == problem.anchor_values.ravel()]
        elif problem.anchored:
            constraints = [x[problem.anchor_index] == problem.anchor_values]
        elif coupled:
            constraints = [problem.quadratic.gauge_row @ x == 0]
        else:
            constraints = [cp.sum(x) == 0]
        model = cp.Problem(cp.Minimize(objective), constraints)
        data, chain, inverse = model.get_problem_data(
            self.cvxpy_solver, solver_opts=options["solver_options"]
        )
        return Compiled(model, x, data, chain, inverse)

    def run(self, problem: Problem, model: Compiled, options: Mapping[str, Any]) -> Outcome:
        raw = model.chain.solve_via_data(
            model.problem, model.data, False, False, options["solver_options"]
        )
        model.problem.unpack_results(raw, model.chain, model.inverse)
        status = str(model.problem.status)
        value = model.variable.value
        stats = model.problem.solver_stats
        if problem.coupled:
            flat = np.full(problem.n * problem.dim, np.nan) if value is None else value
            value = np.reshape(flat, (problem.n, problem.dim))
        return Outcome(
            x=value if value is not None else [float("nan")] * problem.n,
            claimed_converged=status == "optimal",
            backend_status=status,
            iterations=getattr(stats, "num_iters", None),
            message="" if status == "optimal" else f"cvxpy status {status}",
            info={"solver": self.cvxpy_solver, "formulation": options["formulation"]},
        )


class CvxpyClarabel(_Cvxpy):
    name = "cvxpy-clarabel"
    summary = "cvxpy model solved by Clarabel (interior point)"
    cvxpy_solver = "CLARABEL"


class CvxpyOSQP(_Cvxpy):
    name = "cvxpy-osqp"
    summary = "cvxpy model solved by OSQP (ADMM)"
    cvxpy_solver = "OSQP"


class CvxpySCS(_Cvxpy):
    name = "cvxpy-scs"
    summary = "cvxpy model solved by SCS (splitting conic solver)"
    cvxpy_solver = "SCS"
    tight_options: ClassVar[Mapping[str, Any]] = {
        "solver_options": {"eps_abs": 1e-10, "eps_rel": 1e-10}
    }
