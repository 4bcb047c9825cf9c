"""``auto``: the fastest exact method for the problem at hand, chosen from its size and shape.

The rule, from the hard-families sweep (``reports/hard/``) and the side-by-side measurements of
``docs/design.md`` ("How auto chooses"; one thread, relative residual 1e-8, 10^5 nodes):

- up to 2000 nodes, ``sparse-direct``: exact, milliseconds;
- otherwise the growth dimensions ``d`` of breadth-first balls from 6 random centres
  (:func:`relest_opt.core.graph.growth_dimensions`, balls of 1024 nodes: 1.3-2.5 ms whatever the
  size) sort the graph; every centre must agree, since one part of another shape decides
  the Krylov solvers' iterations (a chimera's mesh part: centres there read 1.7-2.5, those
  in its expander part and star of paths 3.7-6.0):
  - all ``d >= 3.2`` (balls grow exponentially from everywhere: expanders, power-law,
    small-world graphs): Jacobi ``cg``, which needs a few dozen iterations there
    (Barabasi-Albert: 0.065 s against 0.25 s for approximate-Cholesky CG). If it has not
    converged after 200 iterations the guess was wrong and ``approx-chol-cg`` solves the
    problem (``info["fallback"]``);
  - all ``d <= 1.3`` (paths, rings, ribbons: separators of a few nodes): ``sparse-direct``,
    whose fill stays linear (ribbon 10 x 10^4: 0.22 s against 0.28 s);
  - else (planar and 3-D meshes, high-contrast and anisotropic weights, geometric graphs):
    ``approx-chol-cg`` (grid: 0.27 s, against 0.30 for apxchol-pcg and 1.2 for cg).

With known nodes (anchors), only the solvers that accept them are candidates: up to 2000
nodes and on graphs whose balls grow at most as in the plane (every ``d <= 2.4``)
``sparse-direct``, whose fill stays near-linear there (anchored 316 x 316 grid: 0.81 s
against 1.75 s for cg), else Jacobi ``cg`` (anchored 46^3 grid: 1.3 s against 64 s for
sparse-direct's factorization); the fast Laplacian preconditioners take no anchors yet.

With a robust ``loss`` (``loss="huber"``, ``"cauchy"``, ``"tukey"``, ``"tls"``; default
``"l2"``, least squares) it hands the problem to ``irls`` for the convex Huber loss and to
``gnc`` for the others (graduated non-convexity), with the loss and its scale; the core then
judges the robust cost's stationarity, as for those solvers.

Where the core's error bound does not certify the answer at ``tol`` (high-contrast or
anisotropic meshes), the chosen Krylov solver continues to the residual the bound asks for
(:meth:`Auto.tighten`, called by the core; ``docs/design.md``, "How auto chooses").
When a package is missing the next candidate is used (``apxchol-pcg``, ``amg-cg``, ``cg``).
``info["chosen"]`` names the solver that ran and ``info["growth_dimensions"]`` the signal;
the chosen solver runs at its defaults, with ``tol`` passed through.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from relest_opt import Outcome, Problem, Solver, get_solver
from relest_opt.core.graph import growth_dimensions
from relest_opt.core.registry import is_available
from relest_opt.core.robust import CONVEX, loss_options
from relest_opt.kit import TOL_OPTION

DIRECT_MAX_NODES = 2000
EXPANDING_DIMENSION = 3.2  # lowest centre seen on power-law graphs 3.7, highest on meshes 2.8
THIN_DIMENSION = 1.3
PLANAR_DIMENSION = 2.4  # anchored: sparse-direct to here (planar <= 2.26; 46^3: 2.42-2.71)
GROWTH_CENTRES = 6  # a part holding half the nodes is missed by all six 1 time in 64
EXPANDING_CG_BUDGET = 200  # Jacobi-CG iterations before an expanding guess is given up

MESH = ["approx-chol-cg", "apxchol-pcg", "amg-cg", "cg"]


def candidates(
    n: int, dimensions: Sequence[float] | None = None, anchored: bool = False
) -> list[str]:
    """Solver names in order of preference for ``n`` nodes whose breadth-first balls grew
    with these ``dimensions`` (one per centre); ``anchored``: among those that accept known
    nodes (``Solver.accepts_anchors``)."""
    if anchored:
        planar = dimensions is None or max(dimensions) <= PLANAR_DIMENSION
        order = ["sparse-direct", "cg"] if n <= DIRECT_MAX_NODES or planar else ["cg"]
        return [name for name in order if get_solver(name).accepts_anchors]
    if n <= DIRECT_MAX_NODES:
        return ["sparse-direct", *MESH]
    if dimensions is not None and min(dimensions) >= EXPANDING_DIMENSION:
        return ["cg", *MESH[:-1]]
    if dimensions is not None and max(dimensions) <= THIN_DIMENSION:
        return ["sparse-direct", *MESH]
    return MESH


class Auto(Solver):
    name = "auto"
    summary = "picks the fastest exact method for the problem's size and shape (its docstring)"
    backend = "relest-opt"
    schema: Mapping[str, Any] = {
        "tol": TOL_OPTION,
        **loss_options("l2"),  # a robust loss routes to irls (convex) or gnc (module text)
    }
    build_reads_values = False  # the probe reads L, and so does every candidate's build
    accepts_anchors = True  # routed to the candidates that do (:func:`candidates`)
    accepts_coupled = True  # every candidate takes coupled states; the probe reads L_s

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        # which candidates can run here is looked up now, as any solver's own import is: it
        # loads their modules and packages, a first-call cost that is not the method's
        shapes = (None,) if problem.n <= DIRECT_MAX_NODES else ((1.0,), (2.0,), (9.0,))
        for dimensions in shapes:  # thin, mesh, expanding
            next((c for c in candidates(problem.n, dimensions) if is_available(c)), None)
        return options

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        if options["loss"] != "l2":  # a robust cost: the reweighting solvers, their inner auto
            name = "irls" if options["loss"] in CONVEX else "gnc"
            robust = {"loss": options["loss"], "scale": options["scale"]}
            model = self._configure(problem, name, options, robust)
            return model, [], {"chosen": name, "growth_dimensions": None}
        dimensions = None
        if problem.n > DIRECT_MAX_NODES:
            # coupled states: the graph's scalar Laplacian (the block one has d rows a node)
            L = problem.surrogate.normal.L if problem.coupled else problem.normal.L
            found = growth_dimensions(L, seeds=GROWTH_CENTRES)
            dimensions = [round(float(d), 3) for d in found]
        order = candidates(problem.n, dimensions, problem.anchored)
        name = next(c for c in order if is_available(c))
        budget = {}
        if name == "cg" and order[0] == "cg" and not problem.anchored:  # the expanding guess
            budget = {"max_iter": EXPANDING_CG_BUDGET, "refinements": 0}
        fallback = [c for c in order[order.index(name) + 1 :] if c != "cg"] if budget else []
        return (
            self._configure(problem, name, options, budget),
            fallback,
            {"chosen": name, "growth_dimensions": dimensions},
        )

    @staticmethod
    def _configure(
        problem: Problem, name: str, options: Mapping[str, Any], extra: Mapping[str, Any]
    ) -> tuple[Any, Mapping[str, Any], Any]:
        chosen = get_solver(name)()
        given = {"tol": options["tol"]} if "tol" in chosen.schema else {}
        merged = chosen.option_schema().merge({**given, **extra}, problem)
        chosen_options = chosen.validate(problem, merged)
        return chosen, chosen_options, chosen.build(problem, chosen_options)

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        (chosen, chosen_options, inner), fallback, info = model
        outcome = chosen.run(problem, inner, chosen_options)
        status = f"{info['chosen']}: {outcome.backend_status}"
        spare = next((c for c in fallback if is_available(c)), None)
        if spare is not None and not outcome.claimed_converged:
            first = f"{info['chosen']} stopped after {outcome.iterations} iterations"
            chosen, chosen_options, inner = self._configure(problem, spare, options, {})
            outcome = chosen.run(problem, inner, chosen_options)
            info = {**info, "chosen": spare, "fallback": first}
            status = f"{spare} (after {first}): {outcome.backend_status}"
        return _as_auto(outcome, status, info)

    def tighten(
        self,
        problem: Problem,
        model: Any,
        options: Mapping[str, Any],
        outcome: Outcome,
        tol: float,
    ) -> Outcome | None:
        """Continue the chosen Krylov solver from its answer to ``tol``, the residual the
        core's error bound asks for (the first solve's answer, ``inaccurate``, met ``tol``
        but not the bound: high-contrast or anisotropic meshes, where a residual of ``tol``
        leaves more than 1e-2 of error). Not after a fallback, nor for a direct solver."""
        (chosen, chosen_options, inner), _, info = model
        if outcome.info.get("chosen") != info["chosen"] or not hasattr(chosen, "resume"):
            return None
        more = chosen.resume(problem, inner, {**chosen_options, "tol": tol}, outcome.x)
        status = f"{info['chosen']}: {more.backend_status} (continued to tol {tol:.1e})"
        total = (outcome.iterations or 0) + (more.iterations or 0)
        return _as_auto(replace(more, iterations=total), status, info)


def _as_auto(outcome: Outcome, status: str, info: Mapping[str, Any]) -> Outcome:
    """The chosen solver's Outcome as auto's: its status and auto's own facts added."""
    return replace(outcome, backend_status=status, info={**outcome.info, **info})
