"""``sigma0`` and ``sigma-eta``: the paper's distributed iterations.

Sigma_0 (eqs. 7-9) is ``x(t+1) = F0 x(t) + u0`` with ``F0 = D^-1 A`` and ``u0 = 1/2 D^-1 x~``:
each agent averages its neighbours' states and corrects with its own measurements. Sigma_eta
(eq. 10) keeps a share ``eta`` of the current state, ``x(t+1) = F_eta x(t) + u_eta`` with
``F_eta = eta I + (1 - eta) F0``; ``eta="optimal"`` uses eq. (22). Each step is one pass of
a compiled CSR kernel writing ``F x + u`` into a reused buffer (``benchmarks/`` and
``reports/performance/`` compare it with one bare scipy mat-vec ``F @ x``); the loop, the
residual check and the options are those of :class:`relest_opt.kit.ConsensusScheme`.

The returned ``x`` is the last iterate, untouched: its gauge is the degree-weighted one,
``d^T x = d^T x0`` for every ``t``, so from ``x0 = 0`` it tends to ``x* - (d^T x* / 1^T d) 1``
rather than the minimum-norm ``x*`` (``docs/design.md``, "The gauge"). Sigma_0 does not converge on
bipartite graphs (``F0`` has the eigenvalue -1); it runs and reports so.

Both take coupled vector states (a ``d x d`` information ``Omega_k`` per measurement,
``docs/design.md``, "Coupled vector states"): eqs. (7)-(10) with blocks, ``F0 = D_b^-1 A_b``
and ``u0 = 1/2 D_b^-1 x~`` where ``D_b`` holds each node's ``d x d`` block degree (half the sum
of its incident informations) and ``A_b`` the off-diagonal blocks of ``-L_b``; each agent
inverts its own ``d x d`` block. ``F0``'s eigenvalues are ``1 - l_i`` with ``l_i`` those of
the block normalized Laplacian ``D_b^-1/2 L_b D_b^-1/2`` (in ``[0, 2]``, ``d`` zeros: the
translations), so eq. (22) gives ``eta*`` from its ``l_1`` (the ``d + 1``-th smallest) and
``l_max`` (``ro.spectral_summary`` computes them on a coupled problem), with eq. (23)'s rate.
The gauge is the block degree-weighted one: ``sum_i D_i x_i`` keeps its start.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt import InvalidOption, Problem, options, spectral_summary
from relest_opt.kit import CONSENSUS_OPTIONS, ConsensusScheme, Plan, Run


class Sigma0(ConsensusScheme):
    name = "sigma0"
    summary = "distributed Sigma_0: x <- F0 x + u0 (eqs. 7-9)"
    converges_on_bipartite = False
    accepts_anchors = True  # anchored agents hold their values (kit.consensus.hold_anchors)
    accepts_coupled = True  # d x d blocks: F0 = D_b^-1 A_b (module text)

    def plan(self, problem: Problem, options: Mapping[str, Any], x0: np.ndarray) -> Plan:
        return Plan(eta=0.0)

    def message(self, problem: Problem, plan: Plan, run: Run) -> str:
        if not run.converged and not run.diverged and problem.is_bipartite and not problem.anchored:
            return (
                "the graph is bipartite, so F0 has the eigenvalue -1 and Sigma_0 oscillates "
                "without converging; use sigma-eta with eta in (0, 1)"
            )
        return super().message(problem, plan, run)


class SigmaEta(ConsensusScheme):
    name = "sigma-eta"
    summary = "distributed Sigma_eta: x <- F_eta x + u_eta (eq. 10), eta='optimal' by eq. 22"
    accepts_anchors = True
    accepts_coupled = True  # d x d blocks; eta* from the block normalized Laplacian (eq. 22)
    schema: Mapping[str, Any] = {
        **CONSENSUS_OPTIONS,
        "eta": options.Number(
            "optimal",
            "memory: the share of its own state each agent keeps (eq. 10); 'optimal': eq. (22)",
            low=0.0,
            high=1.0,
            high_open=True,
            words=("optimal",),
            hint="the range of eq. (10): eta >= 1 makes no progress and eta < 0 is "
            "over-relaxation (solver 'over-relaxation')",
        ),
    }

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        if options["eta"] == 0.0 and problem.is_bipartite and not problem.anchored:
            raise InvalidOption(
                "sigma-eta: eta=0 is Sigma_0, which is not stable on this bipartite graph "
                "(F0 has the eigenvalue -1); choose eta in (0, 1), e.g. eta='optimal'"
            )
        return options

    def plan(self, problem: Problem, options: Mapping[str, Any], x0: np.ndarray) -> Plan:
        if options["eta"] != "optimal":
            return Plan(eta=options["eta"])
        summary = spectral_summary(problem)
        return Plan(eta=summary.eta_star, predicted_rate=summary.rate_eta_star)
