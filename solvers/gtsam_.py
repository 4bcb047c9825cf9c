"""``gtsam-*``: the problem as a GTSAM factor graph (``pip install 'relest-opt[factor-graphs]'``).

Each measurement ``x~_ij`` of ``x_j - x_i`` with weight ``w`` becomes one factor with the
noise model ``Isotropic.Precision(1, w)`` (a weight is an inverse variance), and one prior
pins node 0 at 0: the cost is unchanged by a constant shift, so the pinned optimum is a
least-squares optimum, which is then shifted to mean zero (the minimum-norm gauge of the
centralized solvers; ``info["pinned"]`` names the pinned node).

- ``gtsam-gn``, ``gtsam-lm``: ``BetweenFactorDouble`` factors in a ``NonlinearFactorGraph``,
  solved from zeros by ``GaussNewtonOptimizer`` or ``LevenbergMarquardtOptimizer`` (options:
  ``max_iter``, ``relative_error_tol``, ``ordering``, and ``linear_solver``, GTSAM's
  elimination variant). The problem is linear, so one iteration reaches the optimum and the
  second sees no change; the run claims convergence when the optimizer stopped by its own
  test, before ``max_iter``.
- ``gtsam-elimination``: the linear path: one ``JacobianFactor`` per measurement in a
  ``GaussianFactorGraph``, solved by ``optimize(ordering)`` (multifrontal) or by
  ``eliminateSequential(ordering)``; ``ordering`` is ``colamd`` (GTSAM's default),
  ``metis`` or ``natural``.
- ``gtsam-pcg``: GTSAM's iterative path: Gauss-Newton whose linear steps are solved by
  GTSAM's preconditioned conjugate gradients (``ITERATIVE`` linear solver with
  ``PCGSolverParameters``; ``preconditioner`` ``block-jacobi`` or ``none``, ``pcg_max_iter``,
  ``epsilon_rel``, ``epsilon_abs``). GTSAM's ``SubgraphSolver`` is not offered: in the
  4.3.0 wheel it stopped at residuals near 1e-3 whatever its tolerances, and its spanning
  tree is drawn with unseeded random weights (two runs differ), a setting the Python wrapper
  does not expose.

Coupled vector states (a ``d x d`` information ``Omega_k`` per measurement, ``d = 2, 3``):
``gtsam-gn``, ``gtsam-lm`` and ``gtsam-pcg`` build ``BetweenFactorPoint2`` /
``BetweenFactorPoint3`` factors with ``noiseModel.Gaussian.Information(Omega_k)`` and a
``PriorFactorPoint2/3`` at node 0; ``gtsam-elimination`` one ``JacobianFactor`` per
measurement with the whitened blocks ``-U_k``, ``U_k`` (``Omega_k = U_k^T U_k``) and a unit
noise model (the Python wrapper's ``JacobianFactor`` takes diagonal models only). The
estimate is shifted so that every coordinate has mean zero (the minimum-norm gauge of the
block system).

Robust losses (``loss``, ``scale``: :mod:`relest_opt.core.robust`) on ``gtsam-gn``,
``gtsam-lm`` and ``gtsam-pcg`` wrap every noise model in ``noiseModel.Robust`` with GTSAM's
m-estimator of the same form (``mEstimator.Huber``, ``Cauchy``, ``Tukey``,
``TruncatedLeastSquares``; their ``loss`` equals ``core.robust.Loss.rho``, tested), and the
optimizer starts from the least-squares estimate (``core.robust.least_squares_estimate``,
build time) rather than zeros, where a redescending loss would reject every measurement.
``gtsam-gnc`` is GTSAM's ``GncLMOptimizer`` with the TLS loss (inlier threshold
``0.5 c^2`` on the factor error ``r^2 / 2``), the prior a known inlier, from the same start.

Build time is the construction of the graph: GTSAM's Python API takes factors one at a time,
so it is a Python loop over the measurements, the framework's own cost. Solve time is the
optimizer. GTSAM's default settings are kept except where an option says otherwise.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np

from relest_opt import Outcome, Problem, Solver, options
from relest_opt.core.blocks import whitening
from relest_opt.core.robust import least_squares_estimate, loss_options
from relest_opt.kit import TOL_OPTION, measurements

ORDERINGS = ("colamd", "metis", "natural")
LINEAR_SOLVERS = (
    "MULTIFRONTAL_CHOLESKY",
    "MULTIFRONTAL_QR",
    "SEQUENTIAL_CHOLESKY",
    "SEQUENTIAL_QR",
)
PINNED = 0  # the node the prior holds at 0


M_ESTIMATORS = {
    "huber": "Huber",
    "cauchy": "Cauchy",
    "tukey": "Tukey",
    "tls": "TruncatedLeastSquares",
}


class _Noise:
    """One noise model per distinct weight (unit weights: one model for the whole graph),
    wrapped in ``noiseModel.Robust`` when a robust loss is given."""

    def __init__(self, gtsam: Any, loss: str = "l2", scale: Any = None) -> None:
        self._precision = gtsam.noiseModel.Isotropic.Precision
        self._models: dict[float, Any] = {}
        self._robust = None
        if loss != "l2":
            estimator = getattr(gtsam.noiseModel.mEstimator, M_ESTIMATORS[loss])
            self._robust = (gtsam.noiseModel.Robust.Create, estimator.Create(float(scale)))

    def __call__(self, weight: float) -> Any:
        model = self._models.get(weight)
        if model is None:
            model = self._precision(1, weight)
            if self._robust is not None:
                create, estimator = self._robust
                model = create(estimator, model)
            self._models[weight] = model
        return model


def _initial(gtsam: Any, problem: Problem, robust: bool) -> Any:
    """Zeros, or the least-squares estimate when the loss is robust (module text)."""
    start = least_squares_estimate(problem) if robust else np.zeros(problem.n)
    start = start - start[PINNED]
    initial = gtsam.Values()
    for k in range(problem.n):
        initial.insert(k, float(start[k]))
    return initial


def _ordering(gtsam: Any, graph: Any, name: str) -> Any:
    make = {
        "colamd": gtsam.Ordering.ColamdGaussianFactorGraph,
        "metis": gtsam.Ordering.MetisGaussianFactorGraph,
        "natural": gtsam.Ordering.NaturalGaussianFactorGraph,
    }[name]
    return make(graph)


def _points(gtsam: Any, problem: Problem) -> Iterator[tuple[int, int, np.ndarray, Any]]:
    """``(i, j, y_k, noise model)`` per measurement of a coupled problem: ``y_k`` as a
    point, the model ``Gaussian.Information(Omega_k)``."""
    information = gtsam.noiseModel.Gaussian.Information
    for i, j, y, omega in zip(
        problem.src.tolist(),
        problem.dst.tolist(),
        problem.values,
        problem.information,
        strict=True,
    ):
        yield i, j, np.array(y), information(np.array(omega))


class _Gtsam(Solver):
    requires = ("gtsam",)
    backend = "gtsam"

    def _estimate(self, problem: Problem, value: Any) -> np.ndarray:
        if problem.coupled:
            x = np.array([np.asarray(value(k), dtype=float) for k in range(problem.n)])
            return x - x.mean(axis=0)
        x = np.fromiter((value(k) for k in range(problem.n)), dtype=float, count=problem.n)
        return x - x.mean()


class _Nonlinear(_Gtsam):
    optimizer: ClassVar[str]
    parameters: ClassVar[str]
    accepts_coupled = True  # BetweenFactorPoint2/3 with Gaussian.Information (module text)
    schema: ClassVar[Mapping[str, Any]] = {
        "max_iter": options.Count(100, "optimizer iterations at most", low=1),
        "relative_error_tol": options.Positive(1e-12, "stop when the error changes less"),
        "ordering": options.Choice("colamd", "elimination ordering", choices=ORDERINGS),
        "linear_solver": options.Choice(
            "MULTIFRONTAL_CHOLESKY", "GTSAM's linear solver", choices=LINEAR_SOLVERS
        ),
        **loss_options("l2"),
        "tol": TOL_OPTION,
    }

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import gtsam

        noise = _Noise(gtsam, options["loss"], options["scale"])
        graph = gtsam.NonlinearFactorGraph()
        if problem.coupled:  # robust losses are refused on coupled states by the core
            d = problem.dim
            between = getattr(gtsam, f"BetweenFactorPoint{d}")
            for i, j, value, model in _points(gtsam, problem):
                graph.add(between(i, j, value, model))
            unit = gtsam.noiseModel.Isotropic.Precision(d, 1.0)
            graph.add(getattr(gtsam, f"PriorFactorPoint{d}")(PINNED, np.zeros(d), unit))
            initial = gtsam.Values()
            for k in range(problem.n):
                initial.insert(k, np.zeros(d))
        else:
            for i, j, value, weight in measurements(problem):
                graph.add(gtsam.BetweenFactorDouble(i, j, value, noise(weight)))
            graph.add(gtsam.PriorFactorDouble(PINNED, 0.0, _Noise(gtsam)(1.0)))
            initial = _initial(gtsam, problem, options["loss"] != "l2")
        params = getattr(gtsam, self.parameters)()
        params.setMaxIterations(options["max_iter"])
        params.setRelativeErrorTol(options["relative_error_tol"])
        if options["loss"] != "l2":  # reweighting converges slowly: stop by the relative test
            params.setAbsoluteErrorTol(0.0)
        self.configure(gtsam, params, options)
        return getattr(gtsam, self.optimizer)(graph, initial, params), graph

    def configure(self, gtsam: Any, params: Any, options: Mapping[str, Any]) -> None:
        """The elimination settings (``gtsam-pcg`` replaces them by its iterative ones)."""
        params.setOrderingType(options["ordering"].upper())
        params.setLinearSolverType(options["linear_solver"])

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        optimizer, graph = model
        result = optimizer.optimize()
        iterations = int(optimizer.iterations())
        stopped = iterations < options["max_iter"]
        at = getattr(result, f"atPoint{problem.dim}") if problem.coupled else result.atDouble
        return Outcome(
            x=self._estimate(problem, at),
            claimed_converged=stopped,
            iterations=iterations,
            backend_status="converged" if stopped else "iteration limit",
            message="" if stopped else f"GTSAM stopped at max_iter={options['max_iter']}",
            info={"pinned": problem.nodes[PINNED], "error": float(graph.error(result))},
        )


class GtsamGaussNewton(_Nonlinear):
    name = "gtsam-gn"
    summary = "GTSAM factor graph (BetweenFactorDouble), Gauss-Newton"
    optimizer = "GaussNewtonOptimizer"
    parameters = "GaussNewtonParams"


class GtsamPCG(_Nonlinear):
    name = "gtsam-pcg"
    summary = "GTSAM Gauss-Newton with GTSAM's preconditioned conjugate gradients"
    optimizer = "GaussNewtonOptimizer"
    parameters = "GaussNewtonParams"
    schema: ClassVar[Mapping[str, Any]] = {
        "max_iter": _Nonlinear.schema["max_iter"],
        "relative_error_tol": _Nonlinear.schema["relative_error_tol"],
        "preconditioner": options.Choice(
            "block-jacobi", "GTSAM's PCG preconditioner", choices=("block-jacobi", "none")
        ),
        "pcg_max_iter": options.Count(1000, "CG iterations per linear step", low=1),
        "epsilon_rel": options.Positive(1e-14, "relative residual the CG stops at"),
        "epsilon_abs": options.Positive(1e-14, "absolute residual the CG stops at"),
        **loss_options("l2"),
        "tol": TOL_OPTION,
    }

    def configure(self, gtsam: Any, params: Any, options: Mapping[str, Any]) -> None:
        pcg = gtsam.PCGSolverParameters()
        if options["preconditioner"] == "block-jacobi":
            pcg.preconditioner = gtsam.BlockJacobiPreconditionerParameters()
        else:
            pcg.preconditioner = gtsam.DummyPreconditionerParameters()
        pcg.maxIterations = options["pcg_max_iter"]
        pcg.epsilon_rel = options["epsilon_rel"]
        pcg.epsilon_abs = options["epsilon_abs"]
        params.setLinearSolverType("ITERATIVE")
        params.setIterativeParams(pcg)


class GtsamLevenbergMarquardt(_Nonlinear):
    name = "gtsam-lm"
    summary = "GTSAM factor graph (BetweenFactorDouble), Levenberg-Marquardt"
    optimizer = "LevenbergMarquardtOptimizer"
    parameters = "LevenbergMarquardtParams"


class _Linear(_Gtsam):
    accepts_coupled = True  # JacobianFactor(i, -I, j, I) with Gaussian.Information

    def _graph(self, problem: Problem) -> Any:
        import gtsam

        graph = gtsam.GaussianFactorGraph()
        if problem.coupled:  # the Python wrapper's JacobianFactor takes diagonal models:
            d = problem.dim  # the rows whitened here, U_k (x_j - x_i - y_k), Omega = U^T U
            unit = gtsam.noiseModel.Unit.Create(d)
            U = whitening(problem.information)
            white = np.einsum("kab,kb->ka", U, problem.values)
            for i, j, u, b in zip(
                problem.src.tolist(), problem.dst.tolist(), U, white, strict=True
            ):
                graph.add(gtsam.JacobianFactor(i, -u, j, u, b, unit))
            graph.add(gtsam.JacobianFactor(PINNED, np.eye(d), np.zeros(d), unit))
            return graph
        noise = _Noise(gtsam)
        minus, plus = np.array([[-1.0]]), np.array([[1.0]])
        for i, j, value, weight in measurements(problem):
            graph.add(gtsam.JacobianFactor(i, minus, j, plus, np.array([value]), noise(weight)))
        graph.add(gtsam.JacobianFactor(PINNED, plus, np.zeros(1), noise(1.0)))
        return graph

    def _outcome(self, problem: Problem, solution: Any, **extra: Any) -> Outcome:
        return Outcome(
            x=self._estimate(
                problem, solution.at if problem.coupled else lambda k: solution.at(k)[0]
            ),
            claimed_converged=True,
            backend_status="solved",
            info={"pinned": problem.nodes[PINNED], **extra},
        )


class GtsamElimination(_Linear):
    name = "gtsam-elimination"
    summary = "GTSAM GaussianFactorGraph (JacobianFactor), direct elimination"
    schema: ClassVar[Mapping[str, Any]] = {
        "ordering": options.Choice("colamd", "elimination ordering", choices=ORDERINGS),
        "method": options.Choice(
            "multifrontal", "Bayes tree or Bayes net", choices=("multifrontal", "sequential")
        ),
        "tol": TOL_OPTION,
    }

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import gtsam

        graph = self._graph(problem)
        return graph, _ordering(gtsam, graph, options["ordering"])

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        graph, ordering = model
        if options["method"] == "sequential":
            solution = graph.eliminateSequential(ordering).optimize()
        else:
            solution = graph.optimize(ordering)
        return self._outcome(problem, solution, ordering=options["ordering"])


class GtsamGNC(_Gtsam):
    name = "gtsam-gnc"
    summary = "GTSAM graduated non-convexity (GncLMOptimizer, TLS), robust to outliers"
    conformance_options: ClassVar[Mapping[str, Any]] = {"scale": 1e6}  # TLS = l2 there
    schema: ClassVar[Mapping[str, Any]] = {
        **loss_options("tls", ("tls",)),
        "relative_error_tol": options.Positive(1e-12, "the inner LM's stopping test"),
        "tol": TOL_OPTION,
    }

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        import gtsam

        noise = _Noise(gtsam)
        graph = gtsam.NonlinearFactorGraph()
        for i, j, value, weight in measurements(problem):
            graph.add(gtsam.BetweenFactorDouble(i, j, value, noise(weight)))
        graph.add(gtsam.PriorFactorDouble(PINNED, 0.0, noise(1.0)))
        base = gtsam.LevenbergMarquardtParams()
        base.setRelativeErrorTol(options["relative_error_tol"])
        base.setAbsoluteErrorTol(0.0)
        params = gtsam.GncLMParams(base)
        params.setLossType(gtsam.GncLossType.TLS)
        params.setKnownInliers([graph.size() - 1])  # the prior that pins the gauge
        optimizer = gtsam.GncLMOptimizer(graph, _initial(gtsam, problem, True), params)
        optimizer.setInlierCostThresholds(0.5 * float(options["scale"]) ** 2)
        return optimizer

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        optimizer = model
        result = optimizer.optimize()
        weights = np.asarray(optimizer.getWeights())[:-1]
        binary = bool(np.all((weights == 0.0) | (weights == 1.0)))
        return Outcome(
            x=self._estimate(problem, result.atDouble),
            claimed_converged=binary,
            backend_status="weights binary" if binary else "weights not binary",
            message="" if binary else "GTSAM's GNC ended with weights strictly between 0 and 1",
            info={"pinned": problem.nodes[PINNED], "rejected": int(np.sum(weights < 0.5))},
        )
