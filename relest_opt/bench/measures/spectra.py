"""The paper's spectral quantities and traces (``reports/paper/``): Table I's closed forms of the
ring against its spectrum, Table II's spectral summaries (over draws of a random family), and
the cost gap and MSE of a scheme's iterates (Figures 2-4).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt.bench.measures.base import SMALL_GRAPH, Measurement, Reference, thinned
from relest_opt.core import options as opt
from relest_opt.core.errors import InvalidProblem
from relest_opt.core.problem import Problem
from relest_opt.core.solve import solve


def trace(
    problem: Problem, solver: Any, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """A run with its states kept (for a fixed budget: ``max_iter`` with ``tol = 1e-300``),
    and the curves the paper's figures draw, per kept step: the cost gap phi(x) - phi(x*)
    (:meth:`Problem.cost_gap`, exact as (x - x*)^T L (x - x*)), the MSE of eq. (20) against
    x* as defined (``mse``) and with both centred first (``mse_gauge``), and the plateau
    (d^T x*/1^T d)^2 that the MSE of a degree-weighted limit reaches. Curves are thinned to
    at most 400 points (as :func:`messages`); on graphs of at most 12 nodes the states
    themselves are kept too, with the graph's nodes and edges (to draw it)."""
    x_star = reference()
    sol = solve(problem, solver, **{"record_states": True, **options})
    states = sol.trace.states
    steps = np.arange(states.shape[0]) * sol.trace.every
    steps[-1] = min(steps[-1], sol.iterations)
    mse = np.mean((states - x_star) ** 2, axis=1)
    centred = states - states.mean(axis=1, keepdims=True)
    mse_gauge = np.mean((centred - x_star) ** 2, axis=1)
    d = problem.distributed.degrees
    keep = thinned(states.shape[0])
    info: dict[str, Any] = {
        "steps": steps[keep].tolist(),
        "cost_gap": np.asarray(problem.cost_gap(states, x_star))[keep].tolist(),
        "mse": mse[keep].tolist(),
        "mse_gauge": mse_gauge[keep].tolist(),
        "plateau": float((d @ x_star / d.sum()) ** 2),
    }
    if problem.n <= SMALL_GRAPH:
        info["states"] = states[keep].tolist()
        if problem.graph is not None:
            info["nodes"] = list(problem.graph.nodes)
            info["edges"] = [list(edge) for edge in problem.graph.edges]
    return Measurement(sol, info)


def _summary(graph: Any) -> dict[str, Any]:
    from relest_opt.core.spectral import diameter_rate_bound, spectral_summary

    s = spectral_summary(graph)
    return {
        "n": s.n,
        "diameter": s.diameter,
        "lambda_1": s.lambda_1,
        "lambda_max": s.lambda_max,
        "sigma": s.sigma,
        "eta_star": s.eta_star,
        "rate_sigma0": s.rate_sigma0,
        "rate_eta_star": s.rate_eta_star,
        "is_bipartite": s.is_bipartite,
        "diameter_rate_bound": diameter_rate_bound(s.n, s.diameter),
    }


DRAWN = ("diameter", "eta_star", "rate_sigma0", "rate_eta_star")  # kept per draw


def spectra(
    problem: Problem, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """The spectral summary of the problem's graph (``spectral_summary``: diameter, lambda_1,
    lambda_max, sigma, eta*, the rates of Sigma_0 and Sigma_eta*, bipartiteness) and eq. (25)'s
    bound from the diameter (``diameter_rate_bound``). The quantities of Table II are also kept
    per draw under ``drawn``: with ``draws = N > 1`` the graph is drawn with the seeds s,
    s + 1, ..., s + N - 1 (s: the ``seed=`` of its spec, the run's seed), so one run holds a
    random family's distribution; with the default 1, the problem's graph is the one draw."""
    settings = SPECTRA.merge(options)
    graph = problem.graph
    info: dict[str, Any] = _summary(graph)
    drawn, seeds = [info], [problem.origin.get("seed")]
    if settings["draws"] > 1:
        from relest_opt.graphs.specs import FAMILIES, parse_spec

        spec = graph.graph.get("spec", "")
        family, args, kwargs = parse_spec(spec)
        if "seed" not in kwargs:
            raise InvalidProblem(f"spectra: draws > 1 needs a graph spec with seed=, got {spec!r}")
        seeds = [kwargs["seed"] + k for k in range(settings["draws"])]
        build = FAMILIES[family].build
        drawn = [_summary(build(*args, **{**kwargs, "seed": seed})) for seed in seeds]
    info["drawn"] = {"seeds": seeds, **{key: [d[key] for d in drawn] for key in DRAWN}}
    return Measurement(None, info)


RING_KEYS = ("lambda_1", "lambda_max", "sigma", "eta_star", "rate_eta_star")


def ring_closed_forms(
    problem: Problem, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """Table I: the ring's closed forms (``ring_closed_form``) against ``spectral_summary`` of
    the ring C_k for k = ``smallest`` .. n (n: the problem's ring): the largest discrepancy of
    each quantity (``worst``), the numerical and the closed-form r_eta* of every k (Figure 1),
    and the closed and the n -> inf forms at the sizes ``at`` (the table's columns)."""
    from relest_opt.core.spectral import ring_closed_form, spectral_summary
    from relest_opt.graphs import ring

    settings = RING.merge(options)
    spec = problem.graph.graph.get("spec", "") if problem.graph is not None else ""
    if not spec.startswith("ring:"):
        raise InvalidProblem(f"ring-closed-forms measures rings, not {spec or 'this graph'!r}")
    sizes = list(range(settings["smallest"], problem.n + 1))
    worst = dict.fromkeys(RING_KEYS, 0.0)
    numeric, closed = [], []
    for k in sizes:
        form, summary = ring_closed_form(k), spectral_summary(ring(k))
        for key in RING_KEYS:
            worst[key] = max(worst[key], abs(form[key] - getattr(summary, key)))
        numeric.append(summary.rate_eta_star)
        closed.append(form["rate_eta_star"])
    info = {
        "sizes": sizes,
        "worst": worst,
        "rate_numeric": numeric,
        "rate_closed": closed,
        "forms": {
            str(k): {
                "closed": ring_closed_form(k),
                "asymptotic": ring_closed_form(k, asymptotic=True),
            }
            for k in settings["at"]
        },
    }
    return Measurement(None, info)


SPECTRA = opt.Schema(
    "measurement spectra",
    {"draws": opt.Count(1, "graphs drawn (seeds s .. s + draws - 1) for a random family", low=1)},
)


RING = opt.Schema(
    "measurement ring-closed-forms",
    {
        "smallest": opt.Count(3, "the smallest ring compared (up to the problem's)", low=3),
        "at": opt.IntegerList([36, 37], "ring sizes whose closed forms the table prints", low=3),
    },
)
