"""``amg-cg``: algebraic multigrid (pyamg) as the preconditioner of conjugate gradients.

The hierarchy is built from ``L`` (build time), smoothed aggregation by default
(``method="ruge_stuben"`` for classical AMG; ``seed`` fixes pyamg's random start
vectors), then ``pyamg``'s CG with one V-cycle per
iteration solves ``L x = x~ / 2`` (eq. 4). Multigrid is near-optimal on grids and meshes;
on expanders its coarsening is poor (measured at 10^6 nodes: 28 s of set-up on a random
4-regular graph against 2 s on a 1000 x 1000 grid), where approximate Cholesky is faster.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt import Problem, options
from relest_opt.core.linalg import safe_norm
from relest_opt.kit import LAPLACIAN_OPTIONS, LaplacianIteration

METHODS = ("smoothed_aggregation", "ruge_stuben")

_GLOBAL_GENERATOR = threading.Lock()  # numpy's global generator, which pyamg draws from


class AMGCG(LaplacianIteration):
    name = "amg-cg"
    build_reads_values = False  # the preconditioner sees the matrix only
    coupled_by_coordinate = True  # coupled states: CG on L_b, this preconditioner per coordinate
    summary = "pyamg multigrid-preconditioned CG on L x = x~/2"
    requires = ("pyamg",)
    backend = "pyamg"
    schema: Mapping[str, Any] = {
        **LAPLACIAN_OPTIONS,
        "method": options.Choice("smoothed_aggregation", "AMG flavour", choices=METHODS),
        "seed": options.Count(0, "seed of pyamg's random start vectors"),
    }

    def prepare(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import pyamg

        L = problem.normal.L
        # pyamg draws the start vectors of its spectral-radius estimates from numpy's global
        # generator (``np.random.rand``, no generator argument): a fixed seed makes runs
        # repeatable, the caller's state is put back, and the lock keeps threads solving at
        # once from reseeding it under each other (8 threads on one problem: 4 of 160 runs
        # "Indefinite preconditioner" without it).
        with _GLOBAL_GENERATOR:
            state = np.random.get_state()
            np.random.seed(options["seed"])
            try:
                if options["method"] == "ruge_stuben":
                    return pyamg.ruge_stuben_solver(L), options["method"]
                hierarchy = pyamg.smoothed_aggregation_solver(L, symmetry="symmetric")
                return hierarchy, options["method"]
            finally:
                np.random.set_state(state)

    def inverse(self, model: Any) -> Any:
        return model[0].aspreconditioner(cycle="V").matvec  # one V-cycle

    def iterate(
        self, model: Any, b: np.ndarray, x0: np.ndarray | None, rtol: float, max_iter: int
    ) -> tuple[np.ndarray, int, bool, str]:
        hierarchy, method = model
        residuals: list[float] = []
        with warnings.catch_warnings(record=True) as caught:
            # pyamg's CG stops with a warning when a curvature comes out negative ("indefinite
            # preconditioner" or "matrix": round-off on the singular L near convergence, or a
            # hierarchy that is not positive definite on high-contrast weights). The residual,
            # checked after this call, decides; the warning is the reason given when it fails.
            warnings.simplefilter("always")
            x = hierarchy.solve(
                b, x0=x0, tol=rtol, maxiter=max_iter, accel="cg", residuals=residuals
            )
        used = max(len(residuals) - 1, 0)
        scale = safe_norm(b) or 1.0
        converged = bool(residuals) and residuals[-1] <= rtol * scale
        aborted = [str(w.message).strip() for w in caught if "Indefinite" in str(w.message)]
        if aborted and not converged:  # it stopped at round-off: the true residual decides
            converged = safe_norm(b - hierarchy.levels[0].A @ x) <= rtol * scale
        reason = ""
        if aborted and not converged:
            reason = f"pyamg: {aborted[0]} after {used} iterations"
            if method != "ruge_stuben":
                reason += " (method='ruge_stuben' may converge)"
        return x, used, converged, reason
