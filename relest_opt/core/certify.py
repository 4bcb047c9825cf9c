"""A-posteriori error bound: how far from the least-squares estimate an answer can be.

A small residual does not make a good estimate when ``L`` is ill conditioned: on a grid with
weights over 1e-6..1e6, ``cg`` stops at residual 6e-9 while 7% off, and with weights over
1e-12..1e12 every float64 solver is 100% off at residuals down to 1e-14 (measured against an
80-digit reference; ``docs/design.md``, "Error bound"). The core therefore bounds the error
itself, in the norm the cost's degrees define.

With ``D = diag(L)``, the normalized Laplacian ``N = D^-1/2 L D^-1/2`` (the paper's
``I - D^-1 A`` up to similarity, Sec. IV) and its smallest nonzero eigenvalue ``l_1``, the
error ``e = x - x*`` taken modulo the gauge in the ``D`` inner product satisfies
``N (D^1/2 e) = D^-1/2 g / 2`` with ``g = 2 L x - x~`` (eq. 5), so

    ||D^1/2 e|| / ||D^1/2 x*|| <= (l_max / l_1) (rho + rounding),
    rho = ||D^-1/2 g|| / ||D^-1/2 x~||,

where ``rounding`` bounds the float64 error of computing ``g`` itself and of forming ``x~``
from the measurements (``c eps ||D^-1/2 (2 |L| |x| + |C^T| |W y|)|| / ||D^-1/2 x~||``, ``c``
the largest row count plus 3; ``|C^T| |W y|`` sums each node's ``|w_k y_k|``, which
cancellation can leave far above ``|x~|``).
``l_max <= 2``. ``l_1`` comes from the cheapest source that suffices: Chung's bound
``l_1 >= w_min / (diam vol)`` (diameter bounded by one breadth-first search), then, when the
solver hands over its preconditioner (``Outcome.preconditioner``), half the Ritz value less
its residual from preconditioned LOBPCG (a fraction of a second at 10^5 nodes), then the
spectral summary (dense up to 1000 nodes, shift-invert or Lanczos above; computed up to
:data:`SPECTRAL_MAX_NODES` nodes, :data:`GEOMETRIC_MAX_NODES` on geometric graphs, or whenever
it is already known), less its own round-off. Where the rounding term alone exceeds the
limit, no float64 answer can be certified: the problem is beyond double precision.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import shortest_path

from relest_opt.core.graph import eccentricity
from relest_opt.core.linalg import EPS, safe_norm, spd_lu
from relest_opt.core.linalg import PRECISION_SPREAD as PRECISION_SPREAD  # its first home, kept
from relest_opt.core.problem import Problem
from relest_opt.core.problem_like import ProblemLike
from relest_opt.core.spectral import (
    GEOMETRIC_DIAMETER,
    SummaryKey,
    preconditioned_lambda_1,
    spectral_summary,
)

ERROR_BOUND_LIMIT = 1e-2  # `converged` needs a certified relative error at most this
SPECTRAL_MAX_NODES = 10_000  # above, l_1 is computed only on geometric graphs (0.6 s at 10^4)
GEOMETRIC_MAX_NODES = 200_000  # ... by shift-invert (a 10^5 path: 0.6 s, 316 x 316 grid: 2 s)
UNKNOWN = (
    "error bound not computed: Chung's bound does not suffice and l_1 is unknown (n = {n}: "
    f"computed up to {SPECTRAL_MAX_NODES} nodes, {GEOMETRIC_MAX_NODES} on geometric graphs); "
    "call ro.spectral_summary(problem) first to certify it"
)


CANCELLED = (
    "the measurements cancel to x~ = 0 in float64, but not exactly: the least-squares "
    "estimate need not be 0"
)


class CheckKey(Enum):
    """The keys of what the core's check derives once and keeps (``problem.derived(...,
    keep=True)``): the graph's constants, the floors on ``l_1`` and the spectra behind them."""

    ANCHORED_FLOOR = "anchored-floor"  # Chung's bound with the anchors at 0
    ANCHORED_LAMBDA = "anchored-lambda"  # l_min of the scaled reduced matrix N_FF
    WEIGHTS = "weights"  # the edge weights' range (weight_spread)
    SCALES = "scales"  # D and D^-1/2
    XT_SIZE = "xt-size"  # sum_k |w_k y_k| per node (of the values: not the graph's)
    ROWS = "rows"  # the largest row count of L, plus 2
    CHUNG = "chung"  # Chung's bound
    ECCENTRICITY = "eccentricity"  # hops from node 0 to the farthest
    PRECONDITIONED = "preconditioned"  # preconditioned LOBPCG's l_1 and its steps
    SPECTRAL = "spectral"  # the spectral summary the check computed


@dataclass(frozen=True)
class ErrorBound:
    """The certified relative error of an estimate (``None`` where it could not be bounded).

    ``value`` bounds ``||D^1/2 (x - x*)|| / ||D^1/2 x*||`` modulo the gauge; ``condition``
    is the bound on ``l_max / l_1`` of the normalized Laplacian that was used, ``source``
    where ``l_1`` came from, and ``rounding`` the part of ``value`` that float64 round-off
    alone contributes.
    """

    value: float | None
    condition: float | None
    rounding: float | None
    source: str

    @property
    def beyond_precision(self) -> bool:
        return self.rounding is not None and self.rounding > ERROR_BOUND_LIMIT

    def as_dict(self) -> dict[str, object]:
        return {
            "value": self.value,
            "condition": self.condition,
            "rounding": self.rounding,
            "source": self.source,
        }


@dataclass(frozen=True)
class Ingredients:
    """What the error bound reads of an estimate, over the equations' rows (every node, or
    the free ones of an anchored problem): norms in the ``D^-1/2`` scaling and the graph's
    constants. :func:`ingredients` computes them from the whole problem; an MPI run from its
    ranks' rows, each rank its own (``relest_opt.parallel.mpi``)."""

    gradient: float  # ||D^-1/2 g||, g = 2 L x - x~ (eq. 5)
    xt: float  # ||D^-1/2 x~|| (the reduced right-hand side when anchored)
    size: float  # ||D^-1/2 (2 |L| |x| + |C^T| |W y|)||: what float64 rounds
    data: float  # the largest sum_k |w_k y_k| of a row (x~ = 0 by cancellation or not)
    rows: float  # the largest row count + 3 (the rounding's constant c)
    weights: tuple[float, float]  # the smallest and largest edge weight (weight_spread)
    volume: float  # the sum of D over the rows


def ingredients(problem: Problem, x: np.ndarray, gradient: np.ndarray | None = None) -> Ingredients:
    """The :class:`Ingredients` of ``x`` for the whole ``problem``."""
    x = np.asarray(x, dtype=float)
    g = problem.gradient(x) if gradient is None else gradient
    degrees, scale = _scales(problem)
    size = rounding_scale(degrees, np.abs(x), problem.normal.L @ np.abs(x), _xt_size(problem))
    xt, data = problem.normal.xt, _xt_size(problem)
    if problem.anchored:  # the free nodes' equations (docs/design.md, "Anchors")
        free = problem.free_index
        g, size, xt, scale = g[free], size[free], problem.reduced.xt, scale[free]
        data, degrees = data[free], degrees[free]
    return Ingredients(
        gradient=safe_norm(g * scale),
        xt=safe_norm(xt * scale),
        size=safe_norm(size * scale),
        data=float(data.max()) if data.size else 0.0,
        rows=_row_count(problem),
        weights=weight_spread(problem),
        volume=float(degrees.sum()),
    )


def rounding_scale(
    degrees: np.ndarray, magnitude: np.ndarray, product: np.ndarray, data: np.ndarray
) -> np.ndarray:
    """``2 |L| |x| + |C^T| |W y|`` of some rows, from ``D``, ``|x|``, ``L |x|`` and
    ``sum_k |w_k y_k|`` on them: ``|L| |x| = D |x| + A |x|`` with ``A |x| = D |x| - L |x|``,
    so no adjacency is built (its error, ``eps D |x|``, is nothing beside the ``2 D |x|``
    the sum holds anyway)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return 2.0 * (2.0 * degrees * magnitude - product) + data


def off_diagonal_weights(L: sp.csr_array, first: int = 0) -> np.ndarray:
    """The edge weights in rows of ``L = D - A`` whose row ``i`` is node ``first + i``: its
    off-diagonal entries, negated (the adjacency's own, exactly)."""
    rows = np.repeat(np.arange(first, first + L.shape[0], dtype=L.indices.dtype), np.diff(L.indptr))
    return -L.data[L.indices != rows]


def error_bound(
    problem: Problem,
    x: np.ndarray,
    gradient: np.ndarray | None = None,
    *,
    spectral: bool = True,
    preconditioner: Callable[[np.ndarray], np.ndarray] | None = None,
) -> ErrorBound:
    """Bound the relative error of ``x`` against the least-squares estimate (module text).

    ``spectral=False`` uses only the cheap bounds; ``True`` computes ``l_1`` when they do not
    suffice (cached on the problem) where that costs at most seconds (:func:`_affordable`):
    with ``preconditioner`` (``v -> ~L^+ v``, the solver's own: ``Outcome.preconditioner``)
    by preconditioned LOBPCG (:func:`relest_opt.core.spectral.preconditioned_lambda_1`, a
    fraction of a second at 10^5 nodes), else by the spectral summary.

    Examples
    --------
    >>> import relest_opt as ro
    >>> prob = ro.Problem.simulate(ro.topologies.ring(20), seed=1)
    >>> bound = ro.error_bound(prob, ro.solve(prob, "sparse-direct").x)
    >>> bound.value < 1e-10
    True
    """
    return bound_of(
        problem, ingredients(problem, x, gradient), spectral=spectral, preconditioner=preconditioner
    )


def bound_of(
    problem: ProblemLike,
    parts: Ingredients,
    *,
    spectral: bool = True,
    preconditioner: Callable[[np.ndarray], np.ndarray] | None = None,
    lambda_1: Callable[[], tuple[float, str]] | None = None,
) -> ErrorBound:
    """The error bound from its :class:`Ingredients` (:func:`error_bound`'s arithmetic).

    ``problem`` gives the graph (``n``, ``structure``: the hop distances of Chung's bound)
    and keeps what is computed; ``lambda_1``, when given, computes the spectral ``l_1``
    instead of the problem, which may then be any
    :class:`~relest_opt.core.problem_like.ProblemLike` (an MPI run's ranks each hold only
    part of it: :func:`spectral_lambda_1` on the whole problem, on one rank)."""
    if parts.xt == 0.0:
        if parts.data > 0:  # the measurements cancel to 0 in float64: x* need not be 0
            return ErrorBound(math.inf, math.inf, math.inf, CANCELLED)
        return ErrorBound(None, None, None, "x~ = 0: the estimate is 0, no relative error")
    rho = parts.gradient / parts.xt
    rounding = parts.rows * EPS * parts.size / parts.xt
    floor = _anchored_floor if problem.anchored else _chung_floor
    lam1, source = floor(problem, parts)
    if lam1 <= 0.0 or (rho + rounding) * 2.0 > ERROR_BOUND_LIMIT * lam1:
        known = None if problem.anchored else _known_lambda_1(problem)
        if known is None and spectral and _affordable(problem):
            if not problem.anchored:
                known = _preconditioned_lambda_1(problem, preconditioner)
            if known is None:
                known = (lambda_1 or (lambda: spectral_lambda_1(problem)))()
        if known is None:
            why = UNKNOWN.format(n=problem.n) if spectral else "l_1 not computed (spectral=False)"
            return ErrorBound(None, None, None, why)
        lam1, source = max(lam1, known[0]), known[1]
    if lam1 <= 0.0:
        return ErrorBound(math.inf, math.inf, math.inf, source)
    condition = 2.0 / lam1
    return ErrorBound(condition * (rho + rounding), condition, condition * rounding, source)


def spectral_lambda_1(problem: Problem) -> tuple[float, str]:
    """A floor on ``l_1`` (of ``N``, or of the anchored problem's reduced ``N_FF``) from the
    whole problem's spectrum, less its round-off: the last source of :func:`bound_of`."""
    return _anchored_lambda(problem) if problem.anchored else _spectral_lambda_1(problem)


def _anchored_floor(problem: ProblemLike, parts: Ingredients) -> tuple[float, str]:
    """``l_min(D^-1/2 L_FF D^-1/2) >= w_min / (h vol_F)``, ``h`` the largest hop distance to
    the nearest anchor (Chung's path argument with the anchors at 0)."""

    def compute() -> tuple[float, str]:
        w_min, volume = parts.weights[0], parts.volume
        hops = shortest_path(
            problem.structure.adjacency, unweighted=True, indices=problem.anchor_index
        ).min(axis=0)
        return w_min / (max(1.0, float(hops.max())) * volume), "Chung's bound (anchored)"

    return problem.derived(CheckKey.ANCHORED_FLOOR, compute, keep=True, graph=True)


def _anchored_lambda(problem: Problem) -> tuple[float, str]:
    """The smallest eigenvalue of the scaled reduced matrix: dense up to 2000 free nodes,
    else Lanczos on its inverse (one sparse factorization)."""

    def compute() -> float:
        M = problem.reduced.L
        root = 1.0 / np.sqrt(M.diagonal())
        N = sp.diags_array(root) @ M @ sp.diags_array(root)
        if N.shape[0] <= 2000:
            return float(np.linalg.eigvalsh(N.toarray())[0])
        lu = spd_lu(sp.csc_array(N))
        operator = spla.LinearOperator(N.shape, matvec=lu.solve, dtype=float)
        top = spla.eigsh(operator, k=1, which="LA", return_eigenvectors=False)[0]
        return 1.0 / float(top)

    value = problem.derived(CheckKey.ANCHORED_LAMBDA, compute, keep=True, graph=True)
    return max(value - 2.0 * problem.n * EPS, 0.0), "spectral l_min (anchored)"


def weight_spread(problem: Problem) -> tuple[float, float]:
    """Smallest and largest weight of the graph's edges (parallel measurements merged): the
    off-diagonal entries of ``L = D - A``, negated (the adjacency's own, exactly)."""

    def compute() -> tuple[float, float]:
        weights = off_diagonal_weights(problem.normal.L)
        return float(weights.min()), float(weights.max())

    return problem.derived(CheckKey.WEIGHTS, compute, keep=True, graph=True)


def _scales(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    def compute() -> tuple[np.ndarray, np.ndarray]:
        degrees = problem.normal.L.diagonal()
        return degrees, 1.0 / np.sqrt(degrees)

    return problem.derived(CheckKey.SCALES, compute, keep=True, graph=True)


def _xt_size(problem: Problem) -> np.ndarray:
    """``sum_k |w_k y_k|`` over each node's measurements: the scale of the rounding in forming
    ``x~`` itself, which cancellation can leave far larger than ``|x~|`` (measurements of
    1e-150 that cancel to 1e-165 are 20% off in float64 before any solver starts)."""

    def compute() -> np.ndarray:
        flow = np.abs(problem.weights * problem.values)
        if flow.ndim > 1:
            flow = flow.max(axis=1)
        n = problem.n
        return np.bincount(problem.dst, flow, n) + np.bincount(problem.src, flow, n)

    return problem.derived(CheckKey.XT_SIZE, compute, keep=True)


def _row_count(problem: Problem) -> float:
    return problem.derived(
        CheckKey.ROWS,
        lambda: float(np.diff(problem.normal.L.indptr).max() + 2),  # L's rows: A's + 1
        keep=True,
        graph=True,
    )


def _chung_floor(problem: ProblemLike, parts: Ingredients) -> tuple[float, str]:
    """Chung's ``l_1 >= w_min / (diam vol)``, the diameter bounded by twice the
    eccentricity of node 0 (one breadth-first search)."""

    def compute() -> tuple[float, str]:
        w_min, volume = parts.weights[0], parts.volume
        diameter = max(1.0, min(problem.n - 1.0, 2.0 * _eccentricity(problem)))
        return w_min / (diameter * volume), "Chung's bound"

    return problem.derived(CheckKey.CHUNG, compute, keep=True, graph=True)


def _affordable(problem: ProblemLike) -> bool:
    """Whether computing ``l_1`` costs at most seconds: any graph up to
    :data:`SPECTRAL_MAX_NODES`, geometric ones (paths, rings, grids: cheap factorizations,
    which shift-invert uses) up to :data:`GEOMETRIC_MAX_NODES`."""
    n = problem.n
    if n <= SPECTRAL_MAX_NODES:
        return True
    return n <= GEOMETRIC_MAX_NODES and _eccentricity(problem) > GEOMETRIC_DIAMETER * math.log2(n)


def _eccentricity(problem: ProblemLike) -> float:
    """Hops from node 0 to the farthest node (a lower bound on the diameter, half an upper)."""
    return problem.derived(
        CheckKey.ECCENTRICITY,
        lambda: float(eccentricity(problem.structure.adjacency)),
        keep=True,
        graph=True,
    )


def _known_lambda_1(problem: ProblemLike) -> tuple[float, str] | None:
    """A floor on ``l_1`` from what the problem knows already: preconditioned LOBPCG's, else
    any spectral summary of its graph (the check's own, or one a solver computed)."""
    found = problem.known(CheckKey.PRECONDITIONED)
    if found is not None:
        return _lobpcg_floor(found)
    summary = problem.known(CheckKey.SPECTRAL, SummaryKey)
    return None if summary is None else _floor_of(problem, summary.lambda_1)


PRECONDITIONED_MIN_NODES = 1000  # below, the dense spectrum costs milliseconds


def _preconditioned_lambda_1(
    problem: ProblemLike, preconditioner: Callable[[np.ndarray], np.ndarray] | None
) -> tuple[float, str] | None:
    if preconditioner is None or problem.n <= PRECONDITIONED_MIN_NODES:
        return None
    found = problem.derived(
        CheckKey.PRECONDITIONED,
        lambda: preconditioned_lambda_1(problem, preconditioner),
        keep=True,
        graph=True,
    )
    return None if found is None else _lobpcg_floor(found)


def _lobpcg_floor(found: tuple[float, int]) -> tuple[float, str]:
    floor, steps = found
    return floor, f"preconditioned LOBPCG l_1 ({steps} iterations)"


def _spectral_lambda_1(problem: Problem) -> tuple[float, str]:
    summary = problem.derived(
        CheckKey.SPECTRAL,
        lambda: spectral_summary(problem, diameter="bound"),
        keep=True,
        graph=True,
    )
    return _floor_of(problem, summary.lambda_1)


def _floor_of(problem: ProblemLike, lambda_1: float) -> tuple[float, str]:
    """A computed ``l_1`` less its own round-off (``n eps l_max``, ``l_max <= 2``)."""
    return max(lambda_1 - 2.0 * problem.n * EPS, 0.0), "spectral l_1"
