"""The loop every synchronous distributed scheme shares, and what each scheme plugs into it.

A synchronous scheme is, per step, one exchange of values between neighbours followed by a
local update. Written with the matrices of the distributed view (eqs. 7-10)::

    y(t)   = F_eta x(t) + u_eta                      (one sparse mat-vec: the exchange)
    x(t+1) = y(t)                                    (Sigma_0, Sigma_eta, over-relaxation)
    x(t+1) = update(t, x(t), y(t), x(t-1))           (two-register schemes: heavy ball, ...)

Row ``i`` of ``F_eta`` holds agent ``i``'s own weight and its neighbours' ``(1 - eta) / d_i``,
so the mat-vec is local. The residual of ``x(t)`` comes free with the exchange:
``y(t) - x(t) = -(1 - eta)/2 D^-1 (2 L x(t) - x~)``
(:meth:`relest_opt.problem.Distributed.gradient_from_step`), tested every ``check_every``
steps; the cost ``phi(x(t))`` is recorded at the same steps. Every update here is a linear
combination of ``x(t)``, ``y(t)`` and ``x(t-1)`` with weights summing to 1, so the
degree-weighted sum ``d^T x`` stays at its start (DESIGN section 2): the gauge is
``"degree-weighted"``, unless a scheme reports another ``output`` (``Plan.output``).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from relest_opt import options as check
from relest_opt.problem import Problem
from relest_opt.solver import Outcome, Solver, Trace

CONSENSUS_DEFAULTS: Mapping[str, Any] = {
    "x0": None,
    "max_iter": 10_000,
    "tol": 1e-10,
    "record_states": False,
    "check_every": "auto",
}
AUTO_CHECK_EVERY_FROM = 50_000
AUTO_CHECK_EVERY = 25  # at and above that size: a check costs ~11 vector passes

Update = Callable[[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


@dataclass(frozen=True)
class Plan:
    """A scheme's parameters: the exchange ``F_eta``, the update, and what it predicts.

    ``update(t, x, y, x_prev, out)`` writes ``x(t+1)`` into ``out``; None means
    ``x(t+1) = y(t)``. ``output(x)``, when given, is what the agents report instead of their
    state (the minimum-norm variant); the tolerance is then tested on it, at the cost of one
    more mat-vec per check.
    """

    eta: float
    update: Update | None = None
    output: Callable[[np.ndarray], np.ndarray] | None = None
    predicted_rate: float | None = None
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Model:
    F: sp.csr_array
    u: np.ndarray
    x0: np.ndarray
    plan: Plan


class ConsensusScheme(Solver):
    """Base of the synchronous distributed schemes (see the module docstring).

    Options: ``x0`` (zeros), ``max_iter``, ``tol`` (on ``||2 L x - x~|| / ||x~||``),
    ``record_states`` (keep every checked iterate), ``check_every`` (``"auto"``: every step
    below 50 000 nodes, every 25th above; the reported iteration count is the first checked
    one that meets the tolerance). Subclasses write :meth:`plan` and may add options.
    """

    gauge = "degree-weighted"
    backend = "scipy"
    defaults: ClassVar[Mapping[str, Any]] = CONSENSUS_DEFAULTS
    step_reveals_residual: ClassVar[bool] = True  # y - x is the residual (module docstring)

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        options["max_iter"] = check.count(self.name, "max_iter", options["max_iter"])
        options["tol"] = check.positive(self.name, "tol", options["tol"])
        options["record_states"] = check.flag(self.name, "record_states", options["record_states"])
        if options["check_every"] != "auto":
            options["check_every"] = check.count(
                self.name, "check_every", options["check_every"], 1
            )
        if options["x0"] is not None:
            options["x0"] = problem.check_vector(options["x0"], "x0")
        return options

    def exchange(
        self, problem: Problem, model: Model, options: Mapping[str, Any]
    ) -> Callable[[np.ndarray, np.ndarray], None]:
        """``step(x, out)``: writes ``F x + u`` (what each agent computes from its
        neighbours' values) into ``out``; a lossy network replaces it."""
        return fused_step(model.F, model.u)

    @abc.abstractmethod
    def plan(self, problem: Problem, options: Mapping[str, Any], x0: np.ndarray) -> Plan:
        """The scheme's parameters for this problem and start (build time: may use the
        spectrum)."""

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Model:
        x0 = np.zeros(problem.n) if options["x0"] is None else np.array(options["x0"])
        plan = self.plan(problem, options, x0)
        F, u = problem.distributed.system(plan.eta)
        return Model(F=F, u=u, x0=x0, plan=plan)

    def run(self, problem: Problem, model: Model, options: Mapping[str, Any]) -> Outcome:
        view = problem.distributed
        eta, update, output = model.plan.eta, model.plan.update, model.plan.output
        max_iter, tol = options["max_iter"], options["tol"]
        every = check_interval(options["check_every"], problem.n)
        exchange = self.exchange(problem, model, options)
        x, y, work = model.x0.copy(), np.empty(problem.n), np.empty(problem.n)
        prev, out = (model.x0.copy(), np.empty(problem.n)) if update else (None, None)
        costs: list[float] = []
        residuals: list[float] = []
        states: list[np.ndarray] | None = [] if options["record_states"] else None
        converged = diverged = False
        with np.errstate(over="ignore", invalid="ignore"):  # divergence is reported
            t = 0
            while True:
                exchange(x, y)
                if t % every == 0 or t == max_iter:
                    shown = x if output is None else output(x)
                    if output is None and self.step_reveals_residual:
                        residual, cost = view.check_from_step(x, y, eta, work)
                    else:
                        gradient = problem.gradient(shown)
                        residual = float(np.linalg.norm(gradient)) / problem.residual_scale
                        cost = problem.cost(shown, gradient)
                    costs.append(cost)
                    residuals.append(residual)
                    if states is not None:
                        states.append(shown.copy())
                    if residual <= tol:
                        converged = True
                        break
                    if not math.isfinite(residual):
                        diverged = True
                        break
                if t == max_iter:
                    break
                if update is None:
                    x, y = y, x
                else:
                    update(t, x, y, prev, out)
                    prev, x, out = x, out, prev
                t += 1
        trace = Trace(
            cost=np.array(costs),
            residual=np.array(residuals),
            states=None if states is None else np.array(states),
            every=every,
        )
        return Outcome(
            x=x if output is None else output(x),
            claimed_converged=converged,
            iterations=t,
            trace=trace,
            backend_status=_status_word(converged, diverged),
            message=self.message(problem, model.plan, converged, diverged, max_iter),
            info={
                **model.plan.info,
                **(exchange.info() if hasattr(exchange, "info") else {}),
                "eta": eta,
                "predicted_rate": model.plan.predicted_rate,
                "check_every": every,
            },
        )

    def message(
        self, problem: Problem, plan: Plan, converged: bool, diverged: bool, max_iter: int
    ) -> str:
        """Why the run did not converge ("" when it did)."""
        if converged:
            return ""
        if diverged:
            return "the iteration diverged"
        return f"tolerance not reached in max_iter={max_iter} iterations"


def check_interval(check_every: int | str, n: int) -> int:
    if check_every == "auto":
        return 1 if n < AUTO_CHECK_EVERY_FROM else AUTO_CHECK_EVERY
    return int(check_every)


def fused_step(F: sp.csr_array, u: np.ndarray) -> Callable[[np.ndarray, np.ndarray], None]:
    """``step(x, out)`` writes ``F x + u`` into ``out``: one pass over ``F``, no allocation.

    scipy's compiled CSR kernel accumulates ``out += F x``, so ``out`` starts as a copy of
    ``u``; where that private kernel is missing, the public ``F @ x + u`` is used.
    """
    n = u.size
    indptr, indices, data = F.indptr, F.indices, F.data
    try:
        from scipy.sparse._sparsetools import csr_matvec
    except ImportError:  # pragma: no cover - scipy without the private kernel

        def public(x: np.ndarray, out: np.ndarray) -> None:
            np.add(F @ x, u, out=out)

        return public

    def fused(x: np.ndarray, out: np.ndarray) -> None:
        np.copyto(out, u)
        csr_matvec(n, n, indptr, indices, data, x, out)

    return fused


def _status_word(converged: bool, diverged: bool) -> str:
    if converged:
        return "tolerance reached"
    return "diverged" if diverged else "iteration limit"
