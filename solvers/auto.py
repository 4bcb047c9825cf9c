"""``auto``: the fastest exact method for the problem at hand, chosen from its size and shape.

Measured on this project's grids and random 4-regular graphs (2-core machine, residual 1e-8;
``reports/performance/``): up to about 2000 nodes a sparse factorization is exact and takes
milliseconds; beyond, factorization fill grows quickly (a random 4-regular graph of 10^4
nodes: 2.9 s against 0.02 s for approximate-Cholesky CG), and approximate Cholesky is the
fastest family on grids and other geometric graphs: ``approx-chol-cg`` below 2 x 10^5 nodes
and ``apxchol-pcg`` (compiled PCG loop) above. Expander-like graphs (diameter at most
``4 log2 n``, by a double BFS sweep) are well conditioned and plain Jacobi ``cg`` beats
them all (10^5-node random 4-regular graph: 0.076 s against 0.49 s for approx-chol-cg). When a
package is missing the next candidate (``amg-cg``, then ``cg``) is used. ``info["chosen"]``
names the solver that ran; its options are the chosen solver's defaults, with ``tol`` passed
through.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from relest_opt import Outcome, Problem, Solver, get_solver
from relest_opt.core.registry import is_available
from relest_opt.core.spectral import is_expander_like
from relest_opt.kit import TOL_OPTION

DIRECT_MAX_NODES = 2000
COMPILED_MIN_NODES = 200_000


def candidates(n: int, expander_like: bool = False) -> list[str]:
    """Solver names in order of preference for a problem of ``n`` nodes."""
    if n <= DIRECT_MAX_NODES:
        return ["sparse-direct", "approx-chol-cg", "cg"]
    if expander_like:
        return ["cg", "approx-chol-cg", "apxchol-pcg"]
    if n < COMPILED_MIN_NODES:
        return ["approx-chol-cg", "apxchol-pcg", "amg-cg", "cg"]
    return ["apxchol-pcg", "approx-chol-cg", "amg-cg", "cg"]


class Auto(Solver):
    name = "auto"
    summary = "picks the fastest exact method for the problem's size (see its docstring)"
    backend = "relest-opt"
    schema: Mapping[str, Any] = {
        "tol": TOL_OPTION,
    }

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        expander = problem.n > DIRECT_MAX_NODES and is_expander_like(problem.structure.adjacency)
        name = next(c for c in candidates(problem.n, expander) if is_available(c))
        chosen = get_solver(name)()
        given = {"tol": options["tol"]} if "tol" in chosen.schema else {}
        chosen_options = chosen.validate(problem, chosen.option_schema().merge(given, problem))
        return name, chosen, chosen_options, chosen.build(problem, chosen_options)

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        name, chosen, chosen_options, inner = model
        outcome = chosen.run(problem, inner, chosen_options)
        info = {**outcome.info, "chosen": name}
        return Outcome(
            x=outcome.x,
            claimed_converged=outcome.claimed_converged,
            backend_status=f"{name}: {outcome.backend_status}",
            iterations=outcome.iterations,
            trace=outcome.trace,
            message=outcome.message,
            info=info,
        )
