"""``ceres``: the problem as a Ceres nonlinear least-squares problem (``pyceres``;
``pip install 'relest-opt[factor-graphs]'``).

One residual block per measurement, ``r = sqrt(w) (x_j - x_i - x~_ij)``, over two
one-dimensional parameter blocks (the states of its two nodes), with its Jacobian
``[-sqrt(w), sqrt(w)]``; node 0's block is held constant at 0 (a fixed vertex pins the gauge)
and the result is shifted to mean zero, the minimum-norm gauge. pyceres ships no cost
function of two parameter blocks, so the residual is a Python ``pyceres.CostFunction``: Ceres
calls back into Python once per block and evaluation, the framework's own cost from Python.

Ceres runs its trust-region (Levenberg-Marquardt) minimizer from zeros with the linear solver
``linear_solver`` (``SPARSE_NORMAL_CHOLESKY``, Ceres' recommendation for sparse problems;
``CGNR``, its iterative conjugate gradients on the normal equations; ``DENSE_QR`` for small
problems). Its tolerances (``function_tolerance``, ``gradient_tolerance``,
``parameter_tolerance``, ``max_iter``) default to Ceres' own (1e-6, 1e-10, 1e-8, 50): at
those it usually stops short of the core's residual check and is reported ``inaccurate``;
``tight_options`` tightens them. The run claims convergence when Ceres terminates with
``CONVERGENCE``. Logging is silenced. Build time is the problem's construction, solve time
``pyceres.solve``.

``loss="huber"`` or ``"cauchy"`` (with ``scale`` c, :mod:`relest_opt.core.robust`) gives every
residual block Ceres's ``HuberLoss(c)`` or ``CauchyLoss(c)`` (Ceres's ``1/2 rho(r^2)`` equals
``core.robust.Loss.rho``) and starts from the least-squares estimate instead of zeros;
pyceres exposes no Tukey or truncated loss.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from relest_opt import Outcome, Problem, Solver, options
from relest_opt.core.robust import least_squares_estimate, loss_options
from relest_opt.kit import TOL_OPTION, measurements

LINEAR_SOLVERS = ("SPARSE_NORMAL_CHOLESKY", "CGNR", "DENSE_QR")
TOLERANCES = ("function_tolerance", "gradient_tolerance", "parameter_tolerance")
FIXED = 0  # the node held at 0


def _difference_cost(pyceres: Any) -> type:
    class Difference(pyceres.CostFunction):
        """``sqrt(w) (x_j - x_i - value)`` and its constant Jacobian."""

        def __init__(self, value: float, root_weight: float) -> None:
            super().__init__()
            self.set_num_residuals(1)
            self.set_parameter_block_sizes([1, 1])
            self.value, self.root = value, root_weight

        def Evaluate(self, parameters: Any, residuals: Any, jacobians: Any) -> bool:
            residuals[0] = self.root * (parameters[1][0] - parameters[0][0] - self.value)
            if jacobians is not None:
                if jacobians[0] is not None:
                    jacobians[0][0] = -self.root
                if jacobians[1] is not None:
                    jacobians[1][0] = self.root
            return True

    return Difference


class Ceres(Solver):
    name = "ceres"
    summary = "Ceres (pyceres) trust-region least squares, one residual block per measurement"
    requires = ("pyceres",)
    backend = "pyceres"
    schema: ClassVar[Mapping[str, Any]] = {
        "linear_solver": options.Choice(
            "SPARSE_NORMAL_CHOLESKY", "Ceres' linear solver", choices=LINEAR_SOLVERS
        ),
        **{key: options.Positive(None, f"Ceres' {key}", nullable=True) for key in TOLERANCES},
        "max_iter": options.Count(None, "Ceres' max_num_iterations", low=1, nullable=True),
        **loss_options("l2", ("l2", "huber", "cauchy")),
        "tol": TOL_OPTION,
    }
    tight_options: ClassVar[Mapping[str, Any]] = {
        "function_tolerance": 1e-16,
        "gradient_tolerance": 1e-16,
        "parameter_tolerance": 1e-16,
    }

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import pyceres

        difference = _difference_cost(pyceres)
        robust = options["loss"] != "l2"
        start = least_squares_estimate(problem) if robust else np.zeros(problem.n)
        states = [np.array([value - start[FIXED]]) for value in start]
        model = pyceres.Problem()
        costs = []  # the cost functions (and losses) must outlive the solve
        make_loss = {"huber": pyceres.HuberLoss, "cauchy": pyceres.CauchyLoss}.get(options["loss"])
        for i, j, value, weight in measurements(problem):
            cost = difference(value, math.sqrt(weight))
            loss = make_loss(float(options["scale"])) if make_loss else None
            costs.append((cost, loss))
            model.add_residual_block(cost, loss, [states[i], states[j]])
        model.set_parameter_block_constant(states[FIXED])
        settings = pyceres.SolverOptions()
        settings.linear_solver_type = getattr(pyceres.LinearSolverType, options["linear_solver"])
        settings.logging_type = pyceres.LoggingType.SILENT
        settings.minimizer_progress_to_stdout = False
        for key in TOLERANCES:
            if options[key] is not None:
                setattr(settings, key, options[key])
        if options["max_iter"] is not None:
            settings.max_num_iterations = options["max_iter"]
        return model, states, costs, settings

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        import pyceres

        ceres_problem, states, _, settings = model
        summary = pyceres.SolverSummary()
        pyceres.solve(settings, ceres_problem, summary)
        x = np.array([state[0] for state in states])
        termination = str(summary.termination_type).rsplit(".", 1)[-1]
        converged = termination == "CONVERGENCE"
        return Outcome(
            x=x - x.mean(),
            claimed_converged=converged,
            iterations=int(summary.num_successful_steps + summary.num_unsuccessful_steps),
            backend_status=termination,
            message="" if converged else f"Ceres terminated: {summary.message}",
            info={"fixed": problem.nodes[FIXED], "final_cost": float(summary.final_cost)},
        )
