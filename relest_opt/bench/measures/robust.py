"""Robust estimation against the truth (``reports/robust/``): the error of a robust estimate
relative to clean least squares (over every node, and over the nodes the measurements can
identify: :func:`identifiable`), the 20% case's TLS cost from the planted inliers, and the
detection of the planted outliers.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt.bench.measures.base import Measurement, Reference
from relest_opt.bench.measures.quality import rms_error
from relest_opt.core.problem import Problem
from relest_opt.core.solve import solve


def robust_error(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A robust estimate against the true states (:func:`rms_error`), and the number of
    planted outliers (``outlier_mask``)."""
    sol = solve(problem, solver, **options)
    mask = problem.outlier_mask
    info = {"rms": rms_error(problem, sol.x), "planted": int(mask.sum()) if mask is not None else 0}
    if mask is not None and mask.any():
        from relest_opt.core.robust import TUNING, noise_scale

        known = identifiable(problem, TUNING["tls"] * noise_scale(problem))
        e = np.asarray(sol.x, dtype=float)[known] - problem.true_states[known]
        info["rms_identifiable"] = float(np.sqrt(np.mean((e - e.mean()) ** 2)))
        info["unidentifiable"] = int((~known).sum())
    return Measurement(sol, info)


def identifiable(problem: Problem, c: float) -> np.ndarray:
    """The nodes whose place the measurements decide, from the planted outliers: those of
    the largest component of the good measurements once a cut crossed by a single good
    measurement is cut (a bridge, or a chain with no cycle, whose good measurement has a bad
    twin: no method can tell which of the two is right), less each node, and each edge's two
    nodes, that the rest at the truth, has a place other than the truth's (more than ``2 c``
    away) with at least as many measurements within a window ``2 c`` wide as the truth has
    within ``c`` (gross errors that agree by chance: no consensus or TLS estimator can
    prefer the truth there). Scalar states."""
    import networkx as nx

    good = ~problem.outlier_mask
    edge = problem.edge_of_measurement
    count = np.bincount(edge[good], minlength=problem.m)
    eu, ev = problem.structure.edge_u, problem.structure.edge_v
    graph = nx.Graph()
    graph.add_nodes_from(range(problem.n))
    graph.add_edges_from(zip(eu[count > 0].tolist(), ev[count > 0].tolist(), strict=True))
    single = {(int(a), int(b)) for a, b in zip(eu[count == 1], ev[count == 1], strict=True)}
    cut = [(a, b) for a, b in nx.bridges(graph) if (a, b) in single or (b, a) in single]
    graph.remove_edges_from(cut)
    largest = max(nx.connected_components(graph), key=len)
    known = np.zeros(problem.n, dtype=bool)
    known[list(largest)] = True
    return known & ~_rival_places(problem, c)


def _rival_places(problem: Problem, c: float) -> np.ndarray:
    """The nodes of :func:`identifiable`'s second rule (alone or with an edge's other node)."""
    x, src, dst, n = problem.true_states, problem.src, problem.dst, problem.n
    node = np.concatenate([dst, src])
    other = np.concatenate([src, dst])
    shift = np.concatenate([x[src] + problem.values - x[dst], x[dst] - problem.values - x[src]])
    unit = c / float(np.sqrt(np.median(problem.weights)))

    def rivalled(block: np.ndarray, d: np.ndarray, count: int) -> np.ndarray:
        code = block * 4e6 + np.clip(d, -1e6, 1e6)
        ordered = np.sort(code)
        window = np.searchsorted(ordered, code + 2.0, "right") - np.searchsorted(ordered, code)
        far = np.abs(d + 1.0) > 2.0
        rival = np.zeros(count)
        np.maximum.at(rival, block[far], window[far])
        return rival >= np.bincount(block, np.abs(d) <= 1.0, count)

    out = rivalled(node, shift / unit, n)
    order = np.argsort(node, kind="stable")
    degree = np.bincount(node, minlength=n)
    start = np.cumsum(degree) - degree
    eu, ev = problem.structure.edge_u, problem.structure.edge_v
    ends, partner = np.concatenate([eu, ev]), np.concatenate([ev, eu])
    which = np.concatenate([np.arange(eu.size), np.arange(eu.size)])
    k = degree[ends]
    rep = np.repeat(np.arange(ends.size), k)
    entry = order[start[ends[rep]] + np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)]
    outside = other[entry] != partner[rep]
    pair = rivalled(which[rep][outside], shift[entry][outside] / unit, eu.size)
    out[eu[pair]] = out[ev[pair]] = True
    return out


def planted_tls(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A robust solver's estimate (GNC with TLS) against the TLS fixed point reached from the
    planted inlier set: least squares on the inliers, then TLS reweighting (the solver's
    scale, floor 1e-12) until the iterates move less than 1e-13 (at most 100 steps); the
    TLS cost and the RMS error against the truth of each."""
    from relest_opt.core.robust import Loss, reweighted, robust_cost

    sol = solve(problem, solver, **options)
    loss = Loss(str(sol.options.get("loss", "tls")), sol.options["scale"])
    inliers = (~problem.outlier_mask).astype(float)
    x = solve(reweighted(problem, inliers, floor=1e-12), "sparse-direct").x
    steps = 0
    for steps in range(1, 101):  # noqa: B007 - TLS iterations from the planted inlier set
        step = reweighted(problem, loss.weight(problem.residuals(x)), floor=1e-12)
        new = solve(step, "sparse-direct").x
        if np.max(np.abs(new - x)) < 1e-13:
            break
        x = new
    info = {
        "solver_cost": float(robust_cost(problem, sol.x, loss)),
        "solver_rms": rms_error(problem, sol.x),
        "planted_cost": float(robust_cost(problem, x, loss)),
        "planted_rms": rms_error(problem, x),
        "planted_steps": steps,
    }
    return Measurement(sol, info)


def detection(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """``ro.diagnose`` at the solver's estimate: the suspects (whitened residual over 3
    robust noise scales) scored against the planted outliers (precision, recall, flagged,
    planted), the robust noise scale beside the true noise sd (``origin``), and the Hodge
    shares of the measurement flow."""
    from relest_opt import diagnose

    sol = solve(problem, solver, **options)
    found = diagnose(problem, sol.x, hodge=True)
    score = found.score(problem.outlier_mask)
    info: dict[str, Any] = {
        "precision": score.precision,
        "recall": score.recall,
        "flagged": score.flagged,
        "planted": score.planted,
        "sigma": found.sigma,
        "noise_sd": problem.origin.get("noise_sd", problem.origin.get("noise_sigma")),
    }
    if found.hodge is not None:
        info.update(hodge=dict(found.hodge.shares), triangles=found.hodge.triangles)
    return Measurement(sol, info)
