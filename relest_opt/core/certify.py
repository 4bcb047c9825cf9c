"""A-posteriori error bound: how far from the least-squares estimate an answer can be.

A small residual does not make a good estimate when ``L`` is ill conditioned: on a grid with
weights over 1e-6..1e6, ``cg`` stops at residual 6e-9 while 7% off, and on a tree with
weights 1 and 1e-10 five solvers say their residual is met while 50-100% off in the light
node (``docs/design.md``, "Error bound"). The core therefore bounds the error itself, in the
norm :func:`relest_opt.core.agreement.agreement` compares estimates in: the largest
per-node difference from ``x*`` in the common gauge, relative to the spread of ``x*``,

    err(x) = max_i |e_i - mean(e)| / max_i |x*_i - mean(x*)|,   e = x - x*

(anchored problems: no mean removed from ``e``), so that two certified answers agree.

The error solves ``L e = r`` with ``r = L x - x~ / 2 = g / 2`` (eq. 5; the free rows
``L_FF e_F = r_F`` when anchored). For any vector ``d`` (a *correction*, computed by a few
preconditioned conjugate-gradient steps on ``L d = r``), ``e - mean(e) = (d - mean(d)) + v``
with ``v = L^+ q`` and ``q = r - L d``, and

    max_i |v_i| <= sqrt(G) ||v||_L,   ||v||_L^2 = q^T L^+ q <= E_T(q)

where ``E_T(q)`` is the energy of the flow that routes ``q`` along a spanning tree
(Thomson's principle) and ``G`` bounds every ``u_i^T L^+ u_i``, ``u_i = e_i - 1/n``, by the
energy of the tree flow routing ``u_i`` (``SpanningTree.gauge_resistance``; at most
``2 R_max``, ``R_max`` the largest tree resistance to the root: both from
:mod:`relest_opt.core.tree`), since ``v_i = u_i^T L^+ q`` (Cauchy-Schwarz). So

    max_i |e_i - mean(e)| <= max_i |d_i - mean(d)| + sqrt(G) (sqrt(E_T(q)) + rounding)

is sound for any ``d``, whatever solver produced ``x``. ``r`` is summed from the
measurements' fluxes (:func:`_residual`): a flux's own float64 error is routed by its edge
and costs an energy of order ``eps^2``; the sums into the nodes, and the round-off of
``q = r - L d``, are bounded componentwise and enter by the largest tree-flow norm a
perturbation within those bounds can have (:meth:`SpanningTree.absolute_flow_norm`). The
first term is an estimate of the error itself, the second a rigorous but loose bound on what
the estimate misses; the correction steps stop once the second is within :data:`SHARP`
times the first or the step budget is spent (extended where the verdict hinges on it, where
the bound has no floor, or where it is over :data:`LOOSE` times the first, the further steps
aiming at :data:`AIM` times it), so the bound is within about ``1 + SHARP`` of the estimated
error where the budget allows, and within ``1 + LOOSE`` past it where the further steps
suffice. Dividing by ``max |x - mean x| - bound`` (a floor on the spread of ``x*``) gives
the relative bound. Where the round-off part that no smaller residual removes exceeds the
limit, no float64 answer can be certified: the problem is beyond double precision.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np
import scipy.sparse as sp

from relest_opt.core.blocks import (
    BlockGroundedFactorization,
    apply_blocks,
    block_jacobi,
    block_rows,
    centered,
)
from relest_opt.core.linalg import (
    EPS,
    SAFE_HIGH,
    SAFE_LOW,
    GroundedFactorization,
    safe_norm,
    spd_lu,
)
from relest_opt.core.linalg import PRECISION_SPREAD as PRECISION_SPREAD  # its first home, kept
from relest_opt.core.problem import Problem
from relest_opt.core.tree import SpanningTree, spanning_tree

ERROR_BOUND_LIMIT = 1e-2  # `converged` needs a certified relative error at most this
SHARP = 2.0  # the corrections stop once the loose term is this multiple of the estimate
MIN_STEPS = 8  # correction steps any answer gets (a factorization needs 1 or 2)
STEP_SHARE = 0.25  # ... and this share of the solver's own iterations, where it has more
EXTEND = 4  # where the verdict hinges on the loose term, up to this times as many
LOOSE = 50.0  # ... or where the loose term is more than this multiple of the estimate
AIM = 20.0  # ... those further steps looking again where the loose term would be this multiple
IN_REACH = 0.9  # ... or where the bound is over the limit and the estimate below this of it
ROUNDING_SHARE = 0.5  # the residual is summed more finely where its round-off is over this
# share of the rest of the bound (a third of it: a finer sum would sharpen it 1.5x or more)
NOISE = 1e-2  # ... and from the fluxes at once where the product's round-off is this near it
PRODUCT_SPREAD = 100.0  # ... or where the weights spread beyond this
FACTOR_MAX_NODES = 5000  # without a preconditioner from the solver: LU up to here, else Jacobi

CANCELLED = (
    "the measurements cancel to x~ = 0 in float64, but not exactly: the least-squares "
    "estimate need not be 0"
)


class CheckKey(Enum):
    """The keys of what the core's check derives once and keeps (``problem.derived(...,
    keep=True)``): the graph's constants and the tree and factor of its certificate."""

    WEIGHTS = "weights"  # the edge weights' range (weight_spread)
    XT_SIZE = "xt-size"  # sum_k |w_k y_k| per node (of the values: not the graph's)
    ROWS = "rows"  # the largest row count of L, plus 3
    TREE = "tree"  # the spanning tree of the certificate (core.tree)
    INCIDENCE = "incidence"  # C^T in extended precision (the residual's sums)
    COUNTS = "counts"  # the measurements at each node
    FACTOR = "factor"  # the core's own exact preconditioner (small problems)
    DIAGONAL = "diagonal"  # L's diagonal (the product residual's round-off)


@dataclass(frozen=True)
class ErrorBound:
    """The certified relative error of an estimate (``inf`` where nothing bounds it).

    ``value`` bounds ``err(x)`` (module text: the norm of ``ro.agreement``); ``estimate`` is
    its first term, the corrected estimate of the error itself (relative, like ``value``);
    ``rounding`` the part of ``value`` that float64 round-off alone contributes; ``steps``
    the correction steps taken and ``source`` what they used.
    """

    value: float
    estimate: float
    rounding: float
    source: str
    steps: int = 0

    @property
    def beyond_precision(self) -> bool:
        return self.rounding > ERROR_BOUND_LIMIT

    def as_dict(self) -> dict[str, object]:
        return {
            "value": self.value,
            "estimate": self.estimate,
            "rounding": self.rounding,
            "source": self.source,
            "steps": self.steps,
        }


Preconditioner = Callable[[np.ndarray], np.ndarray]


def error_bound(
    problem: Problem,
    x: np.ndarray,
    *,
    preconditioner: Preconditioner | None = None,
    iterations: int | None = None,
    sums: Sums | None = None,
) -> ErrorBound:
    """Bound the relative error of ``x`` against the least-squares estimate (module text).

    ``preconditioner`` (``v -> ~L^+ v``, the solver's own: ``Outcome.preconditioner``) drives
    the correction steps; without one the core uses an exact factorization up to
    :data:`FACTOR_MAX_NODES` nodes and Jacobi above. ``iterations`` (the solver's) sets the
    step budget: ``max(MIN_STEPS, STEP_SHARE * iterations)``. ``sums``: how the residual is
    summed first (:class:`Sums`; default the cheapest that bounds its round-off here), summed
    again more finely where its round-off shows.

    Examples
    --------
    >>> import relest_opt as ro
    >>> prob = ro.Problem.simulate(ro.topologies.ring(20), seed=1)
    >>> bound = ro.error_bound(prob, ro.solve(prob, "sparse-direct").x)
    >>> bound.value < 1e-10
    True
    """
    x = np.asarray(x, dtype=float)
    if problem.coupled:
        return _block_error_bound(problem, x, preconditioner, iterations)
    anchored = problem.anchored
    rows = problem.free_index if anchored else None  # the equations' rows (None: all)
    xt = problem.reduced.xt if anchored else problem.normal.xt
    if not np.any(xt) and not (anchored and np.any(problem.anchor_values)):
        data = _xt_size(problem)
        inexact = np.any((data if rows is None else data[rows]) > 0)  # 0 in float64 ...
        if inexact and not _cancels_exactly(problem, rows):  # ... but not in exact arithmetic
            return ErrorBound(math.inf, math.inf, math.inf, CANCELLED)
        return _exact_zero(problem, x)
    tree = _tree(problem)
    spread = float(np.max(np.abs(x - x.mean()))) * (1.0 - 4.0 * EPS)
    steps = max(MIN_STEPS, math.ceil(STEP_SHARE * (iterations or 0)))
    how = sums or (Sums.PRODUCT if _product_safe(problem) else Sums.FLUXES)
    residual, eta, flux, missed = _rows(problem, x, rows, how)
    if sums is None and how is Sums.PRODUCT and safe_norm(eta) > NOISE * safe_norm(residual):
        how = Sums.FLUXES  # the product's round-off is near the residual itself: a correction
        residual, eta, flux, missed = _rows(problem, x, rows, how)  # would chase the noise
    K = problem.reduced.L if anchored else problem.normal.L
    apply, source = _preconditioner(problem, K, preconditioner)
    estimate, loose, d, taken = _corrected(K, residual, tree, apply, steps, rows, spread)
    loose, rounding = _parts(problem, tree, K, rows, residual, eta, flux, d, loose)
    for finer in Sums:  # where the round-off matters, sum the residual again, more finely
        if finer.value <= how.value:
            continue
        if not rounding_matters(estimate, loose, rounding, spread):
            break
        if finer is Sums.EXTENDED and LONG_EPS >= EPS:  # no longer type than float64 here
            break
        how = finer
        residual, eta, flux, missed = _rows(problem, x, rows, how)
        loose = _weight(tree, rows) * _flow_norm(tree, residual - K @ d, rows)
        loose, rounding = _parts(problem, tree, K, rows, residual, eta, flux, d, loose)
    return verdict(estimate, missed, loose, rounding, spread, source, taken)


def rounding_matters(estimate: float, loose: float, rounding: float, spread: float) -> bool:
    """Whether to sum the residual again, more finely (:class:`Sums`): where its round-off part
    is over a tenth of the rest of the bound and either over :data:`ROUNDING_SHARE` of it (a
    third of the bound: it would be well above what the correction reached) or the verdict
    may hinge on it (the bound above half the limit: a finer sum may certify, or show the
    problem beyond double precision)."""
    if not math.isfinite(rounding):
        return True
    rest = estimate + loose
    if rounding <= 0.1 * rest:
        return False
    total = rest + rounding
    return rounding > ROUNDING_SHARE * rest or total >= 0.5 * ERROR_BOUND_LIMIT * spread


def verdict(
    estimate: float,
    missed: float,
    loose: float,
    rounding: float,
    spread: float,
    source: str,
    taken: int,
) -> ErrorBound:
    """The relative bound from its parts (module text): the absolute bound ``total`` over
    ``spread - total``, a floor on the spread of ``x*`` (``spread``: ``x``'s, shrunk by its
    round-off); infinite where there is no floor."""
    total = (max(estimate, missed) + loose + rounding) * (1.0 + 4.0 * EPS)
    if not math.isfinite(total) or total >= spread:  # no floor on x*'s spread: parts of it
        parts = (estimate / spread, rounding / spread) if spread > 0 else (math.inf, math.inf)
        return ErrorBound(math.inf, *parts, source, taken)
    floor = spread - total
    return ErrorBound(total / floor, estimate / floor, rounding / floor, source, taken)


class Sums(Enum):
    """How the residual is summed (:func:`_rows`), from the cheapest: ``PRODUCT``, as ``L x -
    x~ / 2`` from the assembled matrix (one sparse product; round-off ``eps (|L| |x| +
    sum |w y|)`` by node, :func:`_product_residual`); ``FLUXES``, from the measurements'
    fluxes (round-off ``eps sum |f|``, far smaller where ``|x|`` is large against the
    residual: :func:`_residual`); ``EXTENDED``, the fluxes in ``np.longdouble``. The bound
    takes the first, the fluxes at once where the product's round-off is within
    :data:`NOISE` of the residual itself (an answer at float64's own accuracy, whose
    correction would only chase that noise), and sums again more finely where its round-off
    part matters (:func:`rounding_matters`): at the default tolerances the product's
    suffices, at a fifth to a third of the fluxes' cost (10^5-10^6 nodes)."""

    PRODUCT = 0
    FLUXES = 1
    EXTENDED = 2


def _rows(
    problem: Problem, x: np.ndarray, rows: np.ndarray | None, how: Sums
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The residual ``r = g / 2`` on the equations' rows (every node, or ``rows``), its
    round-off by node and by edge (:class:`Sums`), and on an anchored problem how far
    ``x`` moved the anchors, whose pull ``|L_FA| |e_A|`` joins the round-off
    (``L_FF e_F = r_F - L_FA e_A``)."""
    if how is Sums.PRODUCT:
        residual, eta, flux = _product_residual(problem, x)
    else:
        residual, eta, flux = _residual(problem, x, how is Sums.EXTENDED)
    if rows is None:
        return residual, eta, flux, 0.0
    moved = np.zeros(problem.n)
    moved[problem.anchor_index] = np.abs(x[problem.anchor_index] - problem.anchor_values)
    missed = float(moved.max())
    if missed > 0.0:
        eta = eta - problem.normal.L @ moved
    return residual[rows], eta[rows], flux, missed


def _parts(
    problem: Problem,
    tree: SpanningTree,
    K: sp.csr_array,
    rows: np.ndarray | None,
    residual: np.ndarray,
    eta: np.ndarray,
    flux: float,
    d: np.ndarray,
    loose: float,
) -> tuple[float, float]:
    """The loose term with the round-off of ``q = r - K d`` and of ``r``'s float64 copy,
    which shrink with the error, and the round-off part that no smaller residual removes
    (``rounding``): each the largest tree-flow norm of a perturbation within its bound
    (their roots add: a weighted 2-norm of sums), with room for the sums' own round-off."""
    return round_off(
        residual, eta, flux, d, loose,
        rows=_row_count(problem), diagonal=_diagonal(problem, K), matvec=lambda v: K @ v,
        absolute_flow=lambda q: _flow_norm(tree, q, rows, True),
        weight=_weight(tree, rows), n=tree.n,
    )  # fmt: skip


def round_off(
    residual: np.ndarray,
    eta: np.ndarray,
    flux: float,
    d: np.ndarray,
    loose: float,
    *,
    rows: float,
    diagonal: np.ndarray,
    matvec: Callable[[np.ndarray], np.ndarray],
    absolute_flow: Callable[[np.ndarray], float],
    weight: float,
    n: int,
) -> tuple[float, float]:
    """:func:`_parts` from arrays: ``rows`` the largest row count of ``K`` plus 3, its
    ``diagonal`` and ``matvec`` (``v -> K v``), ``absolute_flow`` the largest tree-flow norm
    within a componentwise bound, ``weight`` :func:`tree_weight`, ``n`` the tree's nodes
    (one process's vectors, or a rank's rows of them: :mod:`relest_opt.parallel.certify`)."""
    c = rows * EPS
    with np.errstate(over="ignore", invalid="ignore"):
        absolute = np.abs(d)
        extra = (c + EPS) * np.abs(residual) + c * (2.0 * diagonal * absolute - matvec(absolute))
    slack = 1.0 + 4.0 * n * EPS
    rounding = weight * (absolute_flow(eta) + flux) * slack
    loose = (loose + weight * absolute_flow(extra)) * slack
    return loose, rounding


def _weight(tree: SpanningTree, rows: np.ndarray | None) -> float:
    """:func:`tree_weight` of the tree's largest resistance to a root; in the gauge (one
    root), the smaller ``sqrt(SpanningTree.gauge_resistance())``, each node to the mean
    (a third to a half of ``2 R_max`` on grids, rings and expanders)."""
    if rows is not None or tree.roots != 1:
        return tree_weight(float(tree.resistance.max()), tree.n, rows is not None)
    largest = min(2.0 * float(tree.resistance.max()), tree.gauge_resistance())
    return tree_weight(0.5 * largest, tree.n, False)


def tree_weight(largest: float, n: int, anchored: bool) -> float:
    """Node error per unit of the remainder's energy norm, from ``largest`` (``R_max``, the
    largest tree resistance to a root of ``n`` nodes): ``sqrt(2 R_max)`` (any two nodes
    through the root) or, rooted at anchors (``anchored``), ``sqrt(R_max)`` (every node to
    its anchor, where ``e = 0``), with room for the sums' round-off."""
    largest = largest * (1.0 + 2.0 * n * EPS)
    return math.sqrt(largest if anchored else 2.0 * largest)


def _exact_zero(problem: Problem, x: np.ndarray) -> ErrorBound:
    """Every measurement 0 (and every anchor at 0): ``x*`` is 0 in the gauge, exactly. The
    bound is 0 for an estimate that is exactly that, else infinite: its relative error is
    over a spread of 0."""
    exact = not np.any(x) if problem.anchored else bool(np.all(x == x[0]))
    value = 0.0 if exact else math.inf
    return ErrorBound(value, value, 0.0, "x~ = 0: x* is 0, exactly")


LONG_EPS = float(np.finfo(np.longdouble).eps)  # 1.1e-19 on x86-64; float64's eps elsewhere


def _residual(
    problem: Problem, x: np.ndarray, extended: bool = True
) -> tuple[np.ndarray, np.ndarray, float]:
    """``r = g / 2 = C^T f / 2`` from the measurements' fluxes ``f_k = w_k (x_dst - x_src -
    y_k)`` (eq. 5; ``L = C^T W C / 2``, ``x~ = C^T W y``), summed into the nodes in float64
    or, ``extended``, in ``np.longdouble``, with what bounds its round-off: by node, the
    sums' (``gamma(count) sum |f|``; float64's copy of ``r`` is the caller's), and as a
    tree-free energy, the
    fluxes' own (``|f^_k - f_k| <= 4 eps w_k (|x_dst - x_src| + |y_k|)``): a flux is added
    to one node and taken from another, so its error is routed by the edge itself, with
    energy at most ``sum_k err_k^2 / (2 w_k)`` (Thomson's principle, Cauchy-Schwarz over an
    edge's measurements). Summing ``L x`` and ``x~`` apart in float64 instead leaves errors of
    ``eps D |x|`` at every node, which add up over a heavy cluster (1e-2 relative on a 316 x
    316 grid with weights over 1..1e6)."""
    incidence = _incidence(problem) if extended else None
    residual, eta, parts = residual_sums(
        problem.src, problem.dst, problem.weights, problem.values, x, problem.n,
        _counts(problem), incidence,
    )  # fmt: skip
    return residual, eta, flux_round_off(*parts)


def _product_residual(problem: Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``r = L x - x~ / 2`` from the assembled ``L`` and ``x~`` (:attr:`Problem.normal`), with
    a bound on its round-off by node against the exact residual of the measurements: the
    entries of ``L`` are sums of ``w_k / 2`` (at most ``count + nnz`` roundings a row,
    ``nnz <= count + 1``), the product adds ``nnz`` more, so ``(3 count + 4) eps (|L| |x|)``;
    ``x~`` is a sum of ``count`` products, ``(count + 1) eps sum |w y|``, halved; the
    difference ``eps |r|``. No flux term (the fluxes are not formed). ``|L| |x| = 2 D |x| - L
    |x|`` (``L``'s off-diagonal entries are not positive), within a few ``eps`` of itself."""
    normal = problem.normal
    L = normal.L
    residual = L @ x
    residual -= 0.5 * normal.xt
    size = np.abs(x)
    absolute = 2.0 * _diagonal(problem, L) * size - L @ size
    count = _counts(problem).astype(float)
    with np.errstate(over="ignore", invalid="ignore"):
        eta = (3.0 * count + 4.0) * absolute
        eta += (0.5 * (count + 1.0)) * _xt_size(problem)
        eta += np.abs(residual)
        eta *= EPS * (1.0 + 1e-6)
    return residual, eta, 0.0


def _product_safe(problem: Problem) -> bool:
    """Whether to start from :data:`Sums.PRODUCT`: its round-off is bounded (no weight so
    small that halving it loses bits) and likely far below the bound (the weights within
    :data:`PRODUCT_SPREAD` of each other: heavy edges make ``eps |L| |x|`` large where light
    ones make the error large, and the fluxes' sums were then needed anyway, at both costs:
    1.2x the check on a 316 x 316 grid with weights over 1..1e4)."""
    if not problem.weights.size:
        return False
    low, high = float(np.min(problem.weights)), float(np.max(problem.weights))
    return low > 1e6 * SAFE_LOW and high <= PRODUCT_SPREAD * low


def _diagonal(problem: Problem, K: sp.csr_array) -> np.ndarray:
    """The diagonal of ``K``: ``L``'s (the degrees) kept on the problem; any other matrix's
    (an anchored problem's reduced ``L_FF``) computed."""
    if K is not problem.normal.L:
        return K.diagonal()
    return problem.derived(CheckKey.DIAGONAL, lambda: K.diagonal(), keep=True, graph=True)


def residual_sums(
    src: np.ndarray,
    dst: np.ndarray,
    w: np.ndarray,
    y: np.ndarray,
    x: np.ndarray,
    n: int,
    count: np.ndarray,
    incidence: sp.sparray | None = None,
    counted: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """:func:`_residual` from arrays: the pairs ``src -> dst`` (indices into ``x`` and the
    ``n`` rows), ``count`` the pairs at each row, ``incidence`` (``C^T`` in
    ``np.longdouble``, :func:`incidence_of`) for the extended sums (None: float64). Returns
    ``r``, its round-off bound by row, and the fluxes' two energy norms
    (:func:`flux_round_off`) over the pairs ``counted`` (a mask; None: all), so that ranks
    holding pairs twice count each once (:mod:`relest_opt.parallel.certify`)."""
    difference = x[dst]
    difference -= x[src]
    f = w * difference  # f = w d - w y: within 4 eps w (|d| + |y|) of the exact flux too
    wy = w * y
    with np.errstate(over="ignore", invalid="ignore"):  # the fluxes' energy, by parts
        if counted is None:
            parts = (_energy_norm(f, difference, w), _energy_norm(wy, y, w))
        else:
            wc = w[counted]
            parts = (
                _energy_norm(f[counted], difference[counted], wc),
                _energy_norm(wy[counted], y[counted], wc),
            )
    f -= wy
    if incidence is not None:
        residual = (0.5 * (incidence @ f.astype(np.longdouble))).astype(float)
        unit = LONG_EPS
    else:
        residual = np.bincount(dst, f, n)
        residual -= np.bincount(src, f, n)
        residual *= 0.5
        unit = 2.0 * EPS  # two sums, then their difference
    magnitude = np.abs(f, out=f)
    sizes = np.bincount(dst, magnitude, n)
    sizes += np.bincount(src, magnitude, n)
    gamma = count * unit / (1.0 - count * unit) + (0.0 if incidence is not None else EPS)
    eta = 0.5 * gamma * sizes * (1.0 + count * EPS)
    return residual, eta, parts


def flux_round_off(first: float, second: float) -> float:
    """The root of the energy of the fluxes' own round-off (:func:`_residual`), from their
    two energy norms ``||sqrt(w) (x_dst - x_src)||`` and ``||sqrt(w) y||``."""
    return math.sqrt(8.0) * EPS * (first + second) * (1.0 + 4.0 * EPS)


def _energy_norm(wv: np.ndarray, v: np.ndarray, w: np.ndarray) -> float:
    """``||sqrt(w) v||`` from ``wv = w * v`` by one dot product where its square is safe
    (with room for the dot's round-off), else by :func:`safe_norm`."""
    square = float(np.dot(wv, v))
    if SAFE_LOW < square < SAFE_HIGH:
        return math.sqrt(square * (1.0 + (v.size + 2) * EPS))
    return safe_norm(np.sqrt(w) * np.abs(v))


def _incidence(problem: Problem) -> sp.csc_array:
    """``C^T`` (nodes x measurements, +1 at ``dst``, -1 at ``src``) in ``np.longdouble``:
    two entries a column, so it is laid out directly, without sorting."""

    return problem.derived(
        CheckKey.INCIDENCE,
        lambda: incidence_of(problem.src, problem.dst, problem.n),
        keep=True,
        graph=True,
    )


def incidence_of(src: np.ndarray, dst: np.ndarray, n: int) -> sp.csc_array:
    """``C^T`` of the pairs ``src -> dst`` on ``n`` rows, in ``np.longdouble``."""
    m = src.size
    indices = np.empty(2 * m, dtype=np.int64)
    indices[0::2], indices[1::2] = dst, src
    data = np.empty(2 * m, dtype=np.longdouble)
    data[0::2], data[1::2] = 1.0, -1.0
    indptr = np.arange(0, 2 * m + 1, 2, dtype=np.int64)
    return sp.csc_array((data, indices, indptr), shape=(n, m))


def _counts(problem: Problem) -> np.ndarray:
    """The measurements at each node (the terms of its sum): the adjacency's row lengths
    where no pair of nodes is measured twice (its ``2 m`` entries then each one measurement),
    else counted."""

    def compute() -> np.ndarray:
        adjacency = problem.adjacency
        if adjacency.nnz == 2 * problem.src.size:
            return np.diff(adjacency.indptr)
        return np.bincount(problem.dst, minlength=problem.n) + np.bincount(
            problem.src, minlength=problem.n
        )

    return problem.derived(CheckKey.COUNTS, compute, keep=True, graph=True)


@dataclass(frozen=True)
class Space:
    """Where the correction steps' vectors live, and the operations on them that need all of
    a vector: one process's (:func:`_space`), or a rank's rows of each vector, the others
    reached by halo exchanges and allreduces (:mod:`relest_opt.parallel.certify`).

    ``matvec``: ``v -> K v``; ``dot``; ``flow``: the tree-flow norm of a demand, with its
    slack (:func:`_flow_norm`); ``largest``: the estimate's size in the certified norm
    (:func:`_largest`); ``centre``: a copy in the gauge (mean removed; anchored: as is);
    ``nonzero``: whether any entry is."""

    matvec: Callable[[np.ndarray], np.ndarray]
    dot: Callable[[np.ndarray, np.ndarray], float]
    flow: Callable[[np.ndarray], float]
    largest: Callable[[np.ndarray], float]
    centre: Callable[[np.ndarray], np.ndarray]
    nonzero: Callable[[np.ndarray], bool]


def _space(K: sp.csr_array, tree: SpanningTree, rows: np.ndarray | None, block: int) -> Space:
    """One process's :class:`Space` (``rows``: the free nodes of an anchored problem;
    ``block``: a coupled problem's ``d``, else 0)."""
    anchored = rows is not None

    def flow(q: np.ndarray) -> float:
        return _block_flow_norm(tree, q, rows, block) if block else _flow_norm(tree, q, rows)

    def centre(r: np.ndarray) -> np.ndarray:
        if anchored:
            return r.copy()
        return centered(r, block) if block else r - r.mean()

    return Space(
        matvec=lambda v: K @ v,
        dot=lambda a, b: float(a @ b),
        flow=flow,
        largest=lambda d: _largest(d, anchored, block),
        centre=centre,
        nonzero=lambda v: bool(np.any(v)),
    )


def _corrected(
    K: sp.csr_array,
    residual: np.ndarray,
    tree: SpanningTree,
    apply: Preconditioner,
    steps: int,
    rows: np.ndarray | None,
    spread: float,
    block: int = 0,
) -> tuple[float, float, np.ndarray, int]:
    """:func:`corrected` in one process (``rows``: the free nodes of an anchored problem,
    None: every node, in the gauge; ``block``: ``d`` for a coupled problem's flat block
    system, each coordinate centred, flows and the estimate taken per coordinate:
    :func:`_block_error_bound`; 0 for scalar states)."""
    space = _space(K, tree, rows, block)
    return corrected(space, residual, _weight(tree, rows), apply, steps, spread)


def corrected(
    space: Space,
    residual: np.ndarray,
    weight: float,
    apply: Preconditioner,
    steps: int,
    spread: float,
) -> tuple[float, float, np.ndarray, int]:
    """Preconditioned CG on ``K d = r`` from 0 for at most ``steps`` steps. Every ``d`` gives
    a sound bound, but its loose term costs a pass over the tree, so it is evaluated at 0,
    first where the loose term predicted from the preconditioned residual (``loose_0
    sqrt(r^T z / r_0^T z_0)``) falls to :data:`SHARP` of the estimate, then at the step
    where the decay seen between the last two evaluations would bring it to its aim
    (:func:`_due`), and at the last step; the smallest bound is kept. Stops once the
    evaluated loose term is within :data:`SHARP` of the estimate (unless the bound is over
    the limit while the estimate is below :data:`IN_REACH` of it: a certificate in reach
    but not had), or far below what matters (a millionth of the limit times the spread).
    Where the budget is spent with the verdict hinging on the loose term (that case, or the
    bound above half the limit and the estimate below a tenth of it), or with the loose term
    above :data:`LOOSE` times the estimate (the bound far above the error), or with the bound
    over half the spread while the estimate is below 0.4 of it (no floor on ``x*``'s spread:
    a continuation could not size a tighter tolerance from it), it goes on to
    :data:`EXTEND` times the budget, aiming at :data:`AIM` times the estimate (or at what
    settles the verdict, or gives the floor), until none holds. The vectors and their operations are
    ``space``'s (:class:`Space`); ``weight`` is :func:`tree_weight`. Returns the kept
    bound's estimate (``max |d - mean d|``), loose term, ``d`` and steps."""
    d = np.zeros_like(residual)
    flow, matvec, dot = space.flow, space.matvec, space.dot
    first = weight * flow(residual)
    best = (0.0, first, d, 0)
    enough = 1e-6 * ERROR_BOUND_LIMIT * spread
    r = space.centre(residual)
    if not space.nonzero(r) or not math.isfinite(first) or first <= enough:
        return best
    z = apply(r)
    p = z.copy()
    rz = rz0 = dot(r, z)
    limit = ERROR_BOUND_LIMIT * spread
    cap, step = steps, 0
    due = None  # the step of the next evaluation (None: where the prediction falls to SHARP)
    last = (0, first)  # the last evaluation's step and loose term
    while step < cap:
        step += 1
        Kp = matvec(p)
        curvature = dot(p, Kp)
        if not (curvature > 0.0 and math.isfinite(curvature) and rz > 0.0):
            break
        alpha = rz / curvature
        d += alpha * p
        r -= alpha * Kp
        z = apply(r)
        rz_next = dot(r, z)
        estimate = space.largest(d)
        if due is None:
            ready = first * math.sqrt(max(rz_next, 0.0) / rz0) <= SHARP * estimate
        else:
            ready = step >= due
        if ready or step == cap:
            loose = weight * flow(residual - matvec(d))
            if estimate + loose < best[0] + best[1]:
                best = (estimate, loose, d.copy(), step)
            # a certificate in reach but not had: the bound over the limit, the estimate below
            undecided = estimate + loose > limit > estimate / IN_REACH
            if (loose <= SHARP * estimate and not undecided) or loose <= enough:
                break
            at_stake = undecided or (estimate + loose > 0.5 * limit and estimate < 0.1 * limit)
            # no floor on x*'s spread (the relative bound infinite, or above 1) while the
            # estimate leaves room: a continuation (auto's) could not size a tighter tolerance
            floorless = estimate + loose >= 0.5 * spread and estimate < 0.4 * spread
            wanting = at_stake or floorless or loose > LOOSE * estimate
            if step == cap == steps and wanting:  # the verdict hinges on the loose term, or
                cap = EXTEND * steps  # the bound is far above the error: take more steps
            elif cap > steps and not wanting:
                break  # certified with room, within LOOSE of the estimate: enough
            aim = (SHARP if cap == steps else AIM) * estimate
            if at_stake:  # what settles the verdict: the bound below half the limit, or it
                aim = min(aim, 0.4 * (limit - estimate))
            if floorless:  # ... or a floor: the bound below half the spread
                aim = min(aim, 0.45 * spread - estimate)
            due = step + _due(last, (step, loose), aim)
            last = (step, loose)
        p = z + (rz_next / rz) * p
        rz = rz_next
    return best


def _due(before: tuple[int, float], now: tuple[int, float], aim: float) -> int:
    """Steps from ``now`` until the loose term would reach ``aim`` at the geometric rate
    seen from ``before`` to ``now`` (each a step and its loose term): at least 1, and at most
    as many as taken so far (no progress seen: that many), so a rate that speeds up is
    caught by the next look (the loose term falls by the preconditioned CG rate, 1.5-2 a
    step on meshes, faster as it goes on)."""
    (i, a), (j, b) = before, now
    most = max(1, j)
    if not (b > aim > 0.0) or j <= i:
        return 1
    if not (a > b * 1.05):
        return most
    rate = math.log(a / b) / (j - i)
    return int(min(most, max(1, math.ceil(math.log(b / aim) / rate))))


def _largest(d: np.ndarray, anchored: bool, block: int = 0) -> float:
    """The estimate's size in the certified norm: ``max |d - mean d|``, or ``max |d|``
    (``block``: each coordinate's mean removed)."""
    if block and not anchored:
        return float(np.max(np.abs(centered(d, block))))
    return float(np.max(np.abs(d))) if anchored else float(np.max(np.abs(d - d.mean())))


def _flow_norm(
    tree: SpanningTree, q: np.ndarray, rows: np.ndarray | None, absolute: bool = False
) -> float:
    """The root of the tree-flow energy of the demand ``q`` on the equations' rows (every
    node, or ``rows``, the free ones of an anchored problem: the anchors' are 0), with the
    round-off of the subtree sums as slack; ``absolute``: the largest of any demand within
    ``|q|``."""
    if rows is not None:
        full = np.zeros(tree.n)
        full[rows] = q
        q = full
    if absolute:
        return tree.absolute_flow_norm(q)
    return tree.flow_norm(q, slack=tree.sum_error(q))


def _tree(problem: Problem) -> SpanningTree:
    return problem.derived(
        CheckKey.TREE,
        lambda: spanning_tree(
            problem.adjacency, problem.anchor_index if problem.anchored else None
        ),
        keep=True,
        graph=True,
    )


def _preconditioner(
    problem: Problem, K: sp.csr_array, given: Preconditioner | None
) -> tuple[Preconditioner, str]:
    """The correction steps' preconditioner: the solver's, else the core's own exact
    factorization (kept) up to :data:`FACTOR_MAX_NODES` nodes, else Jacobi."""
    if given is not None and not problem.anchored:
        return given, "the solver's preconditioner"
    if K.shape[0] <= FACTOR_MAX_NODES:

        def factor() -> Preconditioner:
            if problem.anchored:
                return spd_lu(sp.csc_array(K)).solve
            return GroundedFactorization(K).solve

        return problem.derived(CheckKey.FACTOR, factor, keep=True, graph=True), "exact LU"
    inverse = 1.0 / _diagonal(problem, K)
    return (lambda v: inverse * v), "Jacobi"


def weight_spread(problem: Problem) -> tuple[float, float]:
    """Smallest and largest weight of the graph's edges (parallel measurements merged): the
    off-diagonal entries of ``L = D - A``, negated (the adjacency's own, exactly)."""

    def compute() -> tuple[float, float]:
        weights = off_diagonal_weights(problem.normal.L)
        return float(weights.min()), float(weights.max())

    return problem.derived(CheckKey.WEIGHTS, compute, keep=True, graph=True)


def off_diagonal_weights(L: sp.csr_array, first: int = 0) -> np.ndarray:
    """The edge weights in rows of ``L = D - A`` whose row ``i`` is node ``first + i``: its
    off-diagonal entries, negated (the adjacency's own, exactly)."""
    rows = np.repeat(np.arange(first, first + L.shape[0], dtype=L.indices.dtype), np.diff(L.indptr))
    return -L.data[L.indices != rows]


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


SPLIT = 134217729.0  # 2^27 + 1: Veltkamp's split of a double into two 26-bit halves
EXACT_PRODUCT = 2.0**-968  # above this, a product's rounding error is a double, exactly
SPLIT_MAX = 2.0**995  # below this, the split does not overflow


def _cancels_exactly(problem: Problem, rows: np.ndarray | None) -> bool:
    """Whether ``x~`` (every row, or ``rows``) is 0 in exact arithmetic, not only in float64:
    each ``w_k y_k`` is split exactly into its float64 product and that product's rounding
    error (Dekker's two-product), and every node's terms are summed exactly
    (``math.fsum``), one node at a time. Only asked when float64's ``x~`` is all 0 (the
    measurements cancel); False where a product is too large or too small to split."""
    w = problem.weights
    values = problem.values if problem.values.ndim > 1 else problem.values[:, None]
    n, src, dst = problem.n, problem.src, problem.dst
    nodes = np.concatenate([dst, src])
    order = np.argsort(nodes, kind="stable")
    starts = np.searchsorted(nodes[order], np.arange(n + 1))
    wanted = np.ones(n, dtype=bool) if rows is None else np.isin(np.arange(n), rows)
    for y in values.T:
        with np.errstate(over="ignore", invalid="ignore"):
            product = w * y
            error = _product_error(w, y, product)
        small = (product != 0.0) & (np.abs(product) < EXACT_PRODUCT)
        splittable = np.all(np.abs(w) < SPLIT_MAX) and np.all(np.abs(y) < SPLIT_MAX)
        if not (splittable and np.all(np.isfinite(error))) or np.any(small):
            return False
        terms = np.concatenate([product, -product])[order]
        errors = np.concatenate([error, -error])[order]
        for i in np.flatnonzero(wanted & (starts[1:] > starts[:-1])):
            a, b = starts[i], starts[i + 1]
            if math.fsum([*terms[a:b], *errors[a:b]]) != 0.0:
                return False
    return True


def _product_error(a: np.ndarray, b: np.ndarray, product: np.ndarray) -> np.ndarray:
    """``a b - fl(a b)`` exactly (Dekker's two-product by Veltkamp's split; no overflow or
    underflow assumed, which the caller checks)."""

    def split(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = SPLIT * v
        high = c - (c - v)
        return high, v - high

    a_high, a_low = split(a)
    b_high, b_low = split(b)
    return ((a_high * b_high - product) + a_high * b_low + a_low * b_high) + a_low * b_low


def _row_count(problem: Problem) -> float:
    return problem.derived(
        CheckKey.ROWS,
        lambda: float(np.diff(problem.normal.L.indptr).max() + 3),  # L's rows: A's + 1
        keep=True,
        graph=True,
    )


# ---------------------------------------------------------------------- coupled states
def _block_error_bound(
    problem: Problem,
    x: np.ndarray,
    preconditioner: Preconditioner | None,
    iterations: int | None,
) -> ErrorBound:
    """:func:`error_bound` of a coupled problem (a ``d x d`` information ``Omega_k`` per
    measurement; ``docs/design.md``, "Coupled vector states"), in the norm

        err(x) = max_(i,c) |e_ic - mean_c e| / max_(i,c) |x*_ic - mean_c x*|

    (each coordinate's mean removed: the gauge is the translations; none when anchored).

    The error solves ``L_b e = r`` on the flat vectors. ``Omega_k >= w_k I`` with ``w_k =
    lambda_min(Omega_k)`` (``problem.weights``), so ``L_b >= L_w (x) I`` for the scalar
    Laplacian ``L_w`` of those weights, and the two have the same null space; hence on the
    range ``L_b^+ <= (L_w (x) I)^+``, and for the remainder ``v = L_b^+ q`` of a correction
    ``d`` (block-preconditioned CG on ``L_b``):

    - energy: ``q^T L_b^+ q <= sum_c q_c^T L_w^+ q_c <= sum_c E_T(q_c)``, each coordinate's
      demand routed along the spanning tree ``T`` of ``L_w`` (Thomson's principle);
    - node: ``(u^T (v_i - v_j))^2 <= a^T L_b^+ a ||v||_Lb^2 <= R_w(i, j) |u|^2 ||v||_Lb^2``
      with ``a = (e_i - e_j) (x) u`` (Cauchy-Schwarz), so ``|v_ic - v_jc| <= sqrt(R_w(i,
      j)) ||v||_Lb <= sqrt(2 R_max) ||v||_Lb``, and ``v`` has every coordinate's mean 0;
      with ``a = (e_i - 1/n) (x) u`` instead, ``|v_ic - mean_c v| <= sqrt(G) ||v||_Lb``,
      ``G`` the tree's gauge resistance (module text).

    So ``max |e - mean e| <= max |d - mean d| + sqrt(G) sqrt(sum_c E_T(q_c))`` (plus
    round-off), the scalar bound with the tree of the smallest eigenvalues; anchored, the
    forest rooted at the anchors and ``sqrt(R_max)``. Round-off: the fluxes ``f_k =
    Omega_k (x_dst - x_src - y_k)`` are within ``(d + 3) eps |Omega_k| (|x_dst - x_src| +
    |y_k|)`` of exact, an error routed by the measurement's own edge (block conductance
    ``Omega_k / 2``, energy at most ``sum_k |delta_k|^2 / (2 lambda_min)``); the sums into
    the nodes enter by the largest tree-flow norm within their componentwise bound, as for
    scalar states. No second pass in extended precision is made."""
    d = problem.dim
    anchored = problem.anchored
    flat = x.reshape(-1)
    rows = block_rows(problem.free_index, d) if anchored else None
    xt = problem.reduced.xt if anchored else problem.normal.xt
    if not np.any(xt) and not (anchored and np.any(problem.anchor_values)):
        if not np.any(problem.values):  # every measurement exactly 0: x* is 0, exactly
            return _exact_zero(problem, x)
        return ErrorBound(math.inf, math.inf, math.inf, CANCELLED)
    tree = _tree(problem)  # of the weights lambda_min(Omega_k): problem.adjacency
    spread = float(np.max(np.abs(centered(flat, d)))) * (1.0 - 4.0 * EPS)
    steps = max(MIN_STEPS, math.ceil(STEP_SHARE * (iterations or 0)))
    residual, eta, flux = _block_residual(problem, x)
    K = problem.reduced.L if anchored else problem.normal.L
    missed = 0.0
    if anchored:  # moved anchors pull on the free rows: |L_FA| |e_A| joins the round-off
        moved = np.zeros_like(x)
        moved[problem.anchor_index] = np.abs(x[problem.anchor_index] - problem.anchor_values)
        missed = float(moved.max())
        if missed > 0.0:
            eta = eta + _absolute(problem.normal.L) @ moved.reshape(-1)
        residual, eta = residual[rows], eta[rows]
    apply, source = _block_preconditioner(problem, K, preconditioner)
    estimate, loose, correction, taken = _corrected(
        K, residual, tree, apply, steps, rows, spread, block=d
    )
    c = _row_count(problem) * EPS
    with np.errstate(over="ignore", invalid="ignore"):
        extra = (c + EPS) * np.abs(residual) + c * (_absolute(K) @ np.abs(correction))
    weight = _weight(tree, rows)
    slack = 1.0 + 4.0 * tree.n * d * EPS
    rounding = weight * (_block_flow_norm(tree, eta, rows, d, True) + flux) * slack
    loose = (loose + weight * _block_flow_norm(tree, extra, rows, d, True)) * slack
    return verdict(estimate, missed, loose, rounding, spread, source, taken)


def _block_residual(problem: Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``r = g / 2`` of a coupled problem, flat, from the fluxes ``f_k = Omega_k (x_dst -
    x_src - y_k)``; the round-off bound of its node sums by row, and the root of the energy
    of the fluxes' own round-off, each routed by its edge (:func:`_block_error_bound`)."""
    src, dst, n, d = problem.src, problem.dst, problem.n, problem.dim
    info = problem.information
    difference = x[dst] - x[src]
    f = apply_blocks(info, difference - problem.values)
    residual = np.empty((n, d))
    sizes = np.empty((n, d))
    magnitude = np.abs(f)
    for k in range(d):
        residual[:, k] = np.bincount(dst, f[:, k], n) - np.bincount(src, f[:, k], n)
        sizes[:, k] = np.bincount(dst, magnitude[:, k], n) + np.bincount(src, magnitude[:, k], n)
    residual *= 0.5
    count = _counts(problem)[:, None]
    unit = 2.0 * EPS  # two sums, then their difference
    gamma = count * unit / (1.0 - count * unit) + EPS
    eta = 0.5 * gamma * sizes * (1.0 + count * EPS)
    with np.errstate(over="ignore", invalid="ignore"):
        size = np.abs(difference) + np.abs(problem.values)
        delta = (d + 3) * EPS * apply_blocks(np.abs(info), size) * (1.0 + 16.0 * EPS)
        flux = safe_norm((delta / np.sqrt(2.0 * problem.weights)[:, None]).ravel())
    return residual.ravel(), eta.ravel(), flux * (1.0 + 8.0 * EPS)


def _block_flow_norm(
    tree: SpanningTree, q: np.ndarray, rows: np.ndarray | None, d: int, absolute: bool = False
) -> float:
    """``sqrt(sum_c flow_norm(q_c)^2)``: each coordinate's demand routed along the scalar
    tree (the free rows of an anchored problem, ``rows``; the anchors' are 0)."""
    if rows is not None:
        full = np.zeros(tree.n * d)
        full[rows] = q
        q = full
    shaped = q.reshape(tree.n, d)
    norms = np.array(
        [
            tree.absolute_flow_norm(shaped[:, k])
            if absolute
            else tree.flow_norm(shaped[:, k], slack=tree.sum_error(shaped[:, k]))
            for k in range(d)
        ]
    )
    return safe_norm(norms) * (1.0 + 2.0 * EPS)


def _absolute(K: sp.sparray) -> sp.csr_array:
    """``|K|`` entry by entry."""
    absolute = sp.csr_array(K, copy=True)
    absolute.data = np.abs(absolute.data)
    return absolute


def _block_preconditioner(
    problem: Problem, K: sp.csr_array, given: Preconditioner | None
) -> tuple[Preconditioner, str]:
    """The correction steps' preconditioner on a coupled problem: the solver's, else the
    core's own exact factorization of ``L_b`` (kept) up to :data:`FACTOR_MAX_NODES` rows,
    else block Jacobi (each node's ``d x d`` block inverted)."""
    if given is not None and not problem.anchored:
        return given, "the solver's preconditioner"
    d = problem.dim
    if K.shape[0] <= FACTOR_MAX_NODES:

        def factor() -> Preconditioner:
            if problem.anchored:
                return spd_lu(sp.csc_array(K)).solve
            return BlockGroundedFactorization(K, d).solve

        return problem.derived(CheckKey.FACTOR, factor, keep=True), "exact LU"
    jacobi = problem.derived(CheckKey.FACTOR, lambda: block_jacobi(K, d), keep=True)
    return (lambda v: jacobi @ v), "block Jacobi"
