"""Asynchronous randomized gossip: ``gossip`` (a node wakes) and ``gossip-edge`` (an edge
wakes, with time averaging).

``gossip``: no common clock; at each tick one agent ``i``, drawn uniformly, wakes, reads its
neighbours' current values (``d_i`` messages) and sets its own to the minimizer of its part of
the cost, ``x_i <- (F0 x + u0)_i`` (eqs. 7-9, one row): randomized Gauss-Seidel on
``2 L x = x~``. Each update lowers ``phi``; the plain iterate converges linearly, in expected
``phi``-gap by at least ``1 - lambda_1(L) / (n d_max)`` per tick, to a least-squares solution
whose constant depends on the draws: gauge ``"free"``. Global scalars: none. Options: ``x0``,
``max_iter`` (ticks), ``tol``, ``seed``, ``check_every`` (default ``2 n`` ticks),
``record_states``; ``info`` counts messages as ``gossip-edge`` does.

``gossip-edge``: no common clock; at each tick one edge ``{i, j}`` wakes, drawn with
probability proportional to its measurement weight ``w_ij + w_ji`` (uniformly for the paper's
unit weights); its two agents exchange their values (2 messages) and set ``x_j - x_i`` to their
combined measurement ``m_ij = (w_ij x~_ij - w_ji x~_ji) / (w_ij + w_ji)`` while keeping
``x_i + x_j``::

    x_i <- (x_i + x_j - m_ij) / 2,    x_j <- (x_i + x_j + m_ij) / 2

(randomized Kaczmarz on the edge equations). With noisy measurements the edge equations are
inconsistent around every cycle, so the iterate never settles: it keeps moving inside a
stationary distribution whose mean solves the normal equations ``2 L x = x~`` (the expected
step is proportional to ``-(2 L x - x~)``, thanks to the weighted draw; Ravazzi, Frasca, Tempo
and Ishii, "Ergodic randomized algorithms and dynamics over networks", 2014). Each agent
therefore also keeps the running average of its own value over the ticks,
``xbar(t) = 1/(t+1) sum x(s)``, which converges to ``x*`` at the ergodic rate
``O(1/sqrt(t))``: it cannot reach residuals like 1e-8 in practice, and says so
(``not_converged``). Since every update keeps ``sum(x)``, from ``x0 = 0`` the estimate has mean
zero: the minimum-norm gauge. Options: ``x0`` (shifted to mean 0, for that reason),
``max_iter`` (ticks), ``tol``, ``seed``, ``check_every`` (ticks between residual checks,
default ``10 m``), ``average`` (False: return the plain iterate), ``record_states``.
``info["messages"]`` counts the values sent (2 per tick), ``info["messages_at_checks"]`` at
each check. On a tree the equations are consistent and the plain iterate converges.

Ticks are applied in runs of consecutive draws that do not interact (disjoint edges; distinct,
non-adjacent nodes), whose updates commute, each run as a few vector operations: the result is
exactly that of the sequential, one-at-a-time process.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp

from relest_opt import Outcome, Problem, Solver, Trace
from relest_opt import options as check


class _Gossip(Solver):
    """Options and checks shared by the two gossip schemes."""

    backend = "numpy"
    defaults: Mapping[str, Any] = {
        "x0": None,
        "max_iter": 10**7,
        "tol": 1e-8,
        "seed": 0,
        "check_every": None,
        "record_states": False,
    }

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        options["max_iter"] = check.count(self.name, "max_iter", options["max_iter"])
        options["tol"] = check.positive(self.name, "tol", options["tol"])
        options["seed"] = check.count(self.name, "seed", options["seed"])
        options["record_states"] = check.flag(self.name, "record_states", options["record_states"])
        if options["check_every"] is not None:
            options["check_every"] = check.count(
                self.name, "check_every", options["check_every"], 1
            )
        if options["x0"] is not None:
            options["x0"] = problem.check_vector(options["x0"], "x0")
        return options


class EdgeGossip(_Gossip):
    name = "gossip-edge"
    summary = "asynchronous randomized edge gossip, time-averaged (ergodic) estimate"
    gauge = "min-norm"
    defaults: Mapping[str, Any] = {**_Gossip.defaults, "max_iter": 10**5, "average": True}

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        options = super().validate(problem, options)
        options["average"] = check.flag(self.name, "average", options["average"])
        if options["x0"] is not None:
            options["x0"] = options["x0"] - options["x0"].mean()  # sum(x) is kept: mean 0
        return options

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        """Per undirected edge: its ends and the combined measurement ``m_ij``."""
        s = problem.structure
        u, v = s.edge_u, s.edge_v
        n = problem.n
        key = np.minimum(problem.src, problem.dst) * n + np.maximum(problem.src, problem.dst)
        edge_key = np.minimum(u, v) * n + np.maximum(u, v)
        slot = np.searchsorted(np.sort(edge_key), key)
        order = np.argsort(edge_key)
        edge_of = order[slot]  # the undirected edge of each measured pair
        # measured x_dst - x_src, as an estimate of x_v - x_u of its edge
        sign = np.where(problem.src == u[edge_of], 1.0, -1.0)
        w = problem.weights
        num = np.bincount(edge_of, w * sign * problem.values, s.m)
        den = np.bincount(edge_of, w, s.m)
        cdf = np.cumsum(den)
        return u, v, num / den, cdf / cdf[-1]

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        u, v, m, cdf = model
        rng = np.random.default_rng(options["seed"])

        def draw(count: int) -> np.ndarray:
            return np.minimum(np.searchsorted(cdf, rng.random(count)), u.size - 1)

        x = np.zeros(problem.n) if options["x0"] is None else np.array(options["x0"])
        total = np.zeros(problem.n)  # sum over past ticks of x(t), t < ticks
        ticks, max_ticks, tol = 0, options["max_iter"], options["tol"]
        every = options["check_every"] or 10 * u.size
        next_check, residuals, costs, sent = 0, [], [], []
        states: list[np.ndarray] | None = [] if options["record_states"] else None
        converged = False
        batch = max(8, int(2 * math.sqrt(problem.n)))
        pending = draw(batch)
        while True:
            if ticks >= next_check or ticks >= max_ticks:
                estimate = total / ticks if (options["average"] and ticks) else x
                gradient = problem.gradient(estimate)
                residual = float(np.linalg.norm(gradient)) / problem.residual_scale
                residuals.append(residual)
                costs.append(problem.cost(estimate, gradient))
                sent.append(2 * ticks)
                if states is not None:
                    states.append(estimate.copy())
                next_check += every
                if residual <= tol:
                    converged = True
                    break
                if ticks >= max_ticks:
                    break
            run_length = _disjoint_prefix(u[pending], v[pending])
            run_length = min(run_length, max_ticks - ticks, next_check - ticks)
            edges = pending[:run_length]
            pending = np.concatenate([pending[run_length:], draw(run_length)])
            a, b = u[edges], v[edges]
            old_a, old_b = x[a], x[b]
            mean = 0.5 * (old_a + old_b)
            new_a, new_b = mean - 0.5 * m[edges], mean + 0.5 * m[edges]
            # sum over the run's ticks of x(t): the edge at position k changes its nodes
            # after tick k, so they hold the old value for k + 1 ticks and the new one after
            total += run_length * x
            later = run_length - 1 - np.arange(run_length)
            total[a] += later * (new_a - old_a)  # a run's nodes are distinct
            total[b] += later * (new_b - old_b)
            x[a], x[b] = new_a, new_b
            ticks += run_length
        estimate = total / ticks if (options["average"] and ticks) else x.copy()
        return Outcome(
            x=estimate,
            claimed_converged=converged,
            iterations=ticks,
            trace=_trace(costs, residuals, states, every),
            backend_status="tolerance reached" if converged else "tick limit",
            message="" if converged else f"tolerance not reached in {ticks} ticks",
            info={
                "messages": 2 * ticks,
                "messages_at_checks": sent,
                "ticks": ticks,
                "averaged": options["average"],
            },
        )


def _trace(costs: list, residuals: list, states: list | None, every: int) -> Trace:
    return Trace(
        cost=np.array(costs),
        residual=np.array(residuals),
        states=None if states is None else np.array(states),
        every=every,
    )


def _disjoint_prefix(a: np.ndarray, b: np.ndarray) -> int:
    """Length of the longest prefix of edges ``(a[k], b[k])`` in which no node repeats."""
    nodes = np.empty(2 * a.size, dtype=np.int64)
    nodes[0::2], nodes[1::2] = a, b
    order = np.argsort(nodes, kind="stable")
    sorted_nodes = nodes[order]
    repeat = sorted_nodes[1:] == sorted_nodes[:-1]
    if not repeat.any():
        return a.size
    first_repeat = int(order[1:][repeat].min())  # position of the earliest second sighting
    return max(first_repeat // 2, 1)


class NodeGossip(_Gossip):
    name = "gossip"
    summary = "asynchronous randomized node gossip (Gauss-Seidel on eq. 4), plain iterate"
    gauge = "free"

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        view = problem.distributed
        conflicts = (view.F0 != 0).astype(np.int8) + sp.eye_array(problem.n, format="csr")
        return view.F0, view.u0, sp.csr_array(conflicts, dtype=np.int8)

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        F, u, conflicts = model
        rng = np.random.default_rng(options["seed"])
        x = np.zeros(problem.n) if options["x0"] is None else np.array(options["x0"])
        degree = np.diff(F.indptr)
        ticks, max_ticks, tol = 0, options["max_iter"], options["tol"]
        every = options["check_every"] or 2 * problem.n
        next_check, residuals, costs, messages, sent = 0, [], [], 0, []
        states: list[np.ndarray] | None = [] if options["record_states"] else None
        converged = False
        batch = max(8, int(2 * math.sqrt(problem.n)))
        pending = rng.integers(0, problem.n, batch)
        while True:
            if ticks >= next_check or ticks >= max_ticks:
                gradient = problem.gradient(x)
                residual = float(np.linalg.norm(gradient)) / problem.residual_scale
                residuals.append(residual)
                costs.append(problem.cost(x, gradient))
                sent.append(messages)
                if states is not None:
                    states.append(x.copy())
                next_check += every
                if residual <= tol:
                    converged = True
                    break
                if ticks >= max_ticks:
                    break
            run_length = _independent_prefix(conflicts, pending)
            run_length = min(run_length, max_ticks - ticks, next_check - ticks)
            nodes = pending[:run_length]
            pending = np.concatenate([pending[run_length:], rng.integers(0, problem.n, run_length)])
            x[nodes] = F[nodes] @ x + u[nodes]  # non-adjacent agents: order does not matter
            messages += int(degree[nodes].sum())
            ticks += run_length
        return Outcome(
            x=x,
            claimed_converged=converged,
            iterations=ticks,
            trace=_trace(costs, residuals, states, every),
            backend_status="tolerance reached" if converged else "tick limit",
            message="" if converged else f"tolerance not reached in {ticks} ticks",
            info={"messages": messages, "messages_at_checks": sent, "ticks": ticks},
        )


def _independent_prefix(conflicts: sp.csr_array, nodes: np.ndarray) -> int:
    """Length of the longest prefix of ``nodes`` with no node repeated or adjacent to another."""
    block = sp.coo_array(conflicts[nodes][:, nodes])
    later = block.col > block.row  # a conflict between positions row < col
    if not later.any():
        return nodes.size
    return max(int(block.col[later].min()), 1)
