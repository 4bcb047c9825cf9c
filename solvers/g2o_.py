"""``g2o``: the problem as a g2o graph (``g2opy``; ``pip install 'relest-opt[factor-graphs]'``).

g2o's own 2-D point type carries the scalar state: one ``VertexPointXY`` per node and one
``EdgePointXY`` per measurement, whose error is ``(p_j - p_i) - z`` with ``z = (x~_ij, 0)``
and information ``diag(w, w)``. The information is diagonal, so the second coordinate is a
separate problem that every node solves at 0, and the first is exactly the relative-
measurement problem. Vertex 0 is fixed at 0 (the gauge) and the result is shifted to mean
zero, the minimum-norm gauge.

Options: ``algorithm`` (``levenberg``, g2o's usual choice, or ``gauss-newton``),
``linear_solver`` (``eigen``: sparse Cholesky, ``dense``, ``pcg``: g2o's preconditioned
conjugate gradients) and ``max_iter`` (iterations of the algorithm, default 20). g2o
reports no convergence status: ``optimize`` returns the iterations it made (0 on failure),
so the run claims success when g2o ran without failing and the core's residual check decides
(``levenberg`` stops after a few damped steps, sometimes just short of 1e-8, and ``pcg`` at
g2o's default inner tolerance is usually ``inaccurate``; ``tight_options`` picks
``gauss-newton``, exact after its first step on this linear problem). Build time is the graph's
construction (a Python loop: g2opy adds vertices and edges one at a time), solve time
``initialize_optimization`` and ``optimize``. Measured on w10000: g2opy 2.3.0's ``add_edge``
slows as the graph grows (1.4 s for the first 16,000 edges, 9 s for the fourth 16,000), so
the build is quadratic in the number of edges from Python.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from relest_opt import Outcome, Problem, Solver, options
from relest_opt.kit import TOL_OPTION, measurements

ALGORITHMS = {
    "levenberg": "OptimizationAlgorithmLevenberg",
    "gauss-newton": "OptimizationAlgorithmGaussNewton",
}
LINEAR_SOLVERS = {
    "eigen": "LinearSolverEigenX",
    "dense": "LinearSolverDenseX",
    "pcg": "LinearSolverPCGX",
}
FIXED = 0  # the vertex held at 0


class G2o(Solver):
    name = "g2o"
    summary = "g2o sparse graph optimizer (VertexPointXY / EdgePointXY)"
    requires = ("g2opy",)
    backend = "g2opy"
    schema: ClassVar[Mapping[str, Any]] = {
        "algorithm": options.Choice("levenberg", "g2o's algorithm", choices=tuple(ALGORITHMS)),
        "linear_solver": options.Choice(
            "eigen", "g2o's linear solver", choices=tuple(LINEAR_SOLVERS)
        ),
        "max_iter": options.Count(20, "iterations of the algorithm", low=1),
        "tol": TOL_OPTION,
    }
    # g2o's Levenberg stops after a few damped steps (residuals near 1e-8 here); Gauss-Newton
    # solves the linear problem exactly in its first step
    tight_options: ClassVar[Mapping[str, Any]] = {"algorithm": "gauss-newton"}

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import g2opy as g2o

        optimizer = g2o.SparseOptimizer()
        block = g2o.BlockSolverX(getattr(g2o, LINEAR_SOLVERS[options["linear_solver"]])())
        optimizer.set_algorithm(getattr(g2o, ALGORITHMS[options["algorithm"]])(block))
        vertices = []
        for k in range(problem.n):
            vertex = g2o.VertexPointXY()
            vertex.set_id(k)
            vertex.set_estimate(np.zeros(2))
            vertex.set_fixed(k == FIXED)
            optimizer.add_vertex(vertex)
            vertices.append(vertex)
        information: dict[float, np.ndarray] = {}
        for i, j, value, weight in measurements(problem):
            edge = g2o.EdgePointXY()
            edge.set_vertex(0, vertices[i])
            edge.set_vertex(1, vertices[j])
            edge.set_measurement(np.array([value, 0.0]))
            if weight not in information:
                information[weight] = weight * np.eye(2)
            edge.set_information(information[weight])
            optimizer.add_edge(edge)
        return optimizer, vertices

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        optimizer, vertices = model
        optimizer.initialize_optimization()
        iterations = int(optimizer.optimize(options["max_iter"]))
        x = np.array([vertex.estimate()[0] for vertex in vertices])
        ran = iterations > 0
        return Outcome(
            x=x - x.mean(),
            claimed_converged=ran,
            iterations=iterations,
            backend_status=f"{iterations} iterations, chi2 {optimizer.chi2():.3g}",
            message="" if ran else "g2o's optimize returned 0 (failure)",
            info={"fixed": problem.nodes[FIXED]},
        )
