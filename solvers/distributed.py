"""``sigma0`` and ``sigma-eta``: the paper's distributed iterations.

Sigma_0 (eqs. 7-9) is ``x(t+1) = F0 x(t) + u0`` with ``F0 = D^-1 A`` and ``u0 = 1/2 D^-1 x~``:
each agent averages its neighbours' states and corrects with its own measurements. Sigma_eta
(eq. 10) keeps a share ``eta`` of the current state, ``x(t+1) = F_eta x(t) + u_eta`` with
``F_eta = eta I + (1 - eta) F0``; ``eta="optimal"`` uses eq. (22). Each step is one pass of
a compiled CSR kernel writing ``F x + u`` into a reused buffer (see ``benchmarks/`` for its
cost against one bare scipy mat-vec ``F @ x``); the residual of ``x(t)`` comes from the step
itself (see :meth:`relest_opt.problem.Distributed.gradient_from_step`), so checking the
tolerance costs no second mat-vec, only a few vector passes, done every ``check_every`` steps.

Options: ``x0`` (zeros), ``max_iter``, ``tol`` (on ``||2 L x - x~|| / ||x~||``),
``record_states`` (keep every checked iterate in the trace; off by default, so long runs on
large graphs keep only two vectors), ``check_every`` (test the tolerance and record the trace
every k steps; ``"auto"``: every step below 50 000 nodes, every 10th above, so that the step
stays a bare mat-vec; the reported iteration count is then the first checked one that meets
the tolerance). The returned ``x`` is the last iterate, untouched: its gauge is the
degree-weighted one, ``d^T x = d^T x0`` for every ``t``, so from ``x0 = 0`` it tends to
``x* - (d^T x* / 1^T d) 1`` rather than the minimum-norm ``x*`` (DESIGN section 2).
Sigma_0 does not converge on bipartite graphs (``F0`` has the eigenvalue -1); it runs and
reports so.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from relest_opt import InvalidOption, Outcome, Problem, Solver, Trace, spectral_summary
from relest_opt import options as check

DEFAULTS = {
    "x0": None,
    "max_iter": 10_000,
    "tol": 1e-10,
    "record_states": False,
    "check_every": "auto",
}
AUTO_CHECK_EVERY_FROM = 50_000


@dataclass(frozen=True)
class Iteration:
    F: sp.csr_array
    u: np.ndarray
    eta: float
    x0: np.ndarray
    predicted_rate: float | None


class _Consensus(Solver):
    gauge = "degree-weighted"
    backend = "scipy"
    defaults: Mapping[str, Any] = DEFAULTS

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

    def _eta(self, problem: Problem, options: Mapping[str, Any]) -> tuple[float, float | None]:
        """The eta to use, and the predicted rate when the spectrum was computed."""
        return 0.0, None

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Iteration:
        eta, predicted = self._eta(problem, options)
        F, u = problem.distributed.system(eta)
        x0 = np.zeros(problem.n) if options["x0"] is None else np.array(options["x0"])
        return Iteration(F=F, u=u, eta=eta, x0=x0, predicted_rate=predicted)

    def run(self, problem: Problem, model: Iteration, options: Mapping[str, Any]) -> Outcome:
        view = problem.distributed
        F, u, eta = model.F, model.u, model.eta
        max_iter, tol = options["max_iter"], options["tol"]
        every = _check_interval(options["check_every"], problem.n)
        x, x_next = model.x0.copy(), np.empty(problem.n)
        step = _stepper(F, u)
        costs: list[float] = []
        residuals: list[float] = []
        states: list[np.ndarray] | None = [] if options["record_states"] else None
        converged = diverged = False
        t = 0
        while True:
            step(x, x_next)  # x_next = F x + u: eq. (10); eq. (7) when eta = 0
            if t % every == 0 or t == max_iter:
                gradient = view.gradient_from_step(x_next - x, eta)
                residual = float(np.linalg.norm(gradient)) / problem.residual_scale
                costs.append(problem.cost(x, gradient))
                residuals.append(residual)
                if states is not None:
                    states.append(x.copy())
                if residual <= tol:
                    converged = True
                    break
                if not math.isfinite(residual):
                    diverged = True
                    break
            if t == max_iter:
                break
            x, x_next = x_next, x
            t += 1
        trace = Trace(
            cost=np.array(costs),
            residual=np.array(residuals),
            states=None if states is None else np.array(states),
            every=every,
        )
        return Outcome(
            x=x,
            claimed_converged=converged,
            iterations=t,
            trace=trace,
            backend_status=_status_word(converged, diverged),
            message=self._message(problem, converged, diverged, eta, max_iter),
            info={"eta": eta, "predicted_rate": model.predicted_rate, "check_every": every},
        )

    def _message(
        self, problem: Problem, converged: bool, diverged: bool, eta: float, max_iter: int
    ) -> str:
        if converged:
            return ""
        if diverged:
            return "the iteration diverged"
        if eta == 0.0 and problem.is_bipartite:
            return (
                "the graph is bipartite, so F0 has the eigenvalue -1 and Sigma_0 oscillates "
                "without converging; use sigma-eta with eta in (0, 1)"
            )
        return f"tolerance not reached in max_iter={max_iter} iterations"


def _check_interval(check_every: int | str, n: int) -> int:
    if check_every == "auto":
        return 1 if n < AUTO_CHECK_EVERY_FROM else 10
    return int(check_every)


def _stepper(F: sp.csr_array, u: np.ndarray) -> Callable[[np.ndarray, np.ndarray], None]:
    """``step(x, out)`` writes ``F x + u`` into ``out``: one pass over ``F``, no allocation.

    scipy's compiled CSR kernel accumulates ``out += F x``, so ``out`` starts as a copy of
    ``u``; where that private kernel is missing, the public ``F @ x + u`` is used.
    """
    n = u.size
    indptr, indices, data = F.indptr, F.indices, F.data
    try:
        from scipy.sparse._sparsetools import csr_matvec
    except ImportError:  # pragma: no cover - scipy without the private kernel
        csr_matvec = None

    if csr_matvec is None:  # pragma: no cover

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


class Sigma0(_Consensus):
    name = "sigma0"
    summary = "distributed Sigma_0: x <- F0 x + u0 (eqs. 7-9)"
    converges_on_bipartite = False


class SigmaEta(_Consensus):
    name = "sigma-eta"
    summary = "distributed Sigma_eta: x <- F_eta x + u_eta (eq. 10), eta='optimal' by eq. 22"
    defaults: Mapping[str, Any] = {**DEFAULTS, "eta": "optimal"}

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        options = super().validate(problem, options)
        eta = options["eta"]
        if eta == "optimal":
            return options
        if isinstance(eta, bool) or not isinstance(eta, (int, float)) or not math.isfinite(eta):
            raise InvalidOption(
                f"sigma-eta: eta must be 'optimal' or a number in [0, 1), got {eta!r}"
            )
        if not 0.0 <= eta < 1.0:
            raise InvalidOption(
                f"sigma-eta: eta={eta} is outside [0, 1), the range of eq. (10): eta >= 1 "
                "makes no progress and eta < 0 is over-relaxation, not Sigma_eta; use "
                "eta='optimal' or a value in [0, 1)"
            )
        if eta == 0.0 and problem.is_bipartite:
            raise InvalidOption(
                "sigma-eta: eta=0 is Sigma_0, which is not stable on this bipartite graph "
                "(F0 has the eigenvalue -1); choose eta in (0, 1), e.g. eta='optimal'"
            )
        options["eta"] = float(eta)
        return options

    def _eta(self, problem: Problem, options: Mapping[str, Any]) -> tuple[float, float | None]:
        if options["eta"] != "optimal":
            return options["eta"], None
        summary = spectral_summary(problem)
        return summary.eta_star, summary.rate_eta_star
