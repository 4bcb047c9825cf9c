"""Uncertainty of the least-squares estimate: each node's error variance, covariances, and
effective resistances.

With measurements ``y_e = x_j - x_i + noise``, noise variance ``1 / w_e`` (weights are inverse
variances), the estimate's covariance is ``Sigma = (C^T W C)^+ = (2 L)^+`` in the minimum-norm
gauge (eqs. 3-5; ``docs/design.md``), and ``(2 L_FF)^-1`` on the free nodes ``F`` when the
nodes ``A`` are known (anchors; their variance is 0). A node's variance is its effective
resistance to the reference (Barooah and Hespanha, IEEE CSM 2007): with one anchor ``a``,
``Var x_i = R(i, a)``.

Methods
-------
``"exact"``
    Ground one node (the anchors, when given), factor ``M = 2 L_FF`` once, and compute
    ``diag(M^-1)`` by selected inversion on the factor's pattern
    (:mod:`relest_opt.quality.selected_inverse`); the minimum-norm gauge follows from
    ``Sigma = P G P`` (``G``: the grounded inverse padded with zeros, ``P = I - 1 1^T / n``):
    ``Sigma_ii = G_ii - 2 (G 1)_i / n + 1^T G 1 / n^2``. Measured here: 0.05 s on a 100 x 100
    grid (with numba; 0.35 s without), where GTSAM 4.3.0's ``Marginals`` takes 7 s
    (``reports/quality``).
``"estimate"``
    Random projection (Johnson-Lindenstrauss; Spielman and Srivastava 2011):
    ``Sigma_ii = ||W^1/2 C Sigma e_i||^2``, so with ``k`` random sign vectors ``q_t`` over the
    measurements, ``y_t = Sigma C^T W^1/2 q_t`` (one Laplacian solve each) and
    ``Sigma_ii ~ (1/k) sum_t y_t[i]^2``, unbiased. ``error`` is each node's standard error,
    ``std_t(y_t[i]^2) / sqrt(k)``, measured from the probes themselves; 3 standard errors
    cover the exact value at all but a few nodes in a thousand. Solves: one factorization
    up to ``FACTOR_MAX_NODES`` nodes, else ``apxchol-pcg`` (or ``cg``) per probe.

Coupled vector states (a ``d x d`` information ``Omega_k`` per measurement,
``problem.coupled``): the covariance is ``Sigma = (2 L_b)^+`` (``C_b^T C_b = 2 L_b``, the
whitened block system; ``core.blocks``), and each node's marginal is a ``d x d`` block
(:attr:`Uncertainty.covariance`; ``variance`` is its diagonal). ``"exact"`` grounds one
node's ``d`` rows (or the anchors'), takes the diagonal blocks ``G_ii`` of the grounded
inverse by selected inversion (:func:`~relest_opt.quality.selected_inverse.inverse_blocks`)
and the minimum-norm gauge from ``Sigma = Pi G Pi``, ``Pi = (I - 1 1^T / n) (x) I_d`` (the
projection off the translations; ``Pi G Pi = L^+`` for any generalized inverse ``G``):
``Sigma_ii = G_ii - (H_i + H_i^T) / n + S / n^2`` with ``H_i = sum_j G_ij`` (``d`` solves)
and ``S = sum_i H_i``. ``"estimate"`` averages ``y_t[i] y_t[i]^T`` over the probes
``y_t = Sigma C_b^T q_t`` (one factorization, up to ``FACTOR_MAX_NODES`` nodes).
"""

from __future__ import annotations

import time
from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from relest_opt.core.blocks import BlockGroundedFactorization, block_rows, centered
from relest_opt.core.errors import InvalidProblem, SolverFailed
from relest_opt.core.linalg import GroundedFactorization
from relest_opt.core.problem import Problem
from relest_opt.quality.selected_inverse import inverse_blocks, inverse_diagonal

METHODS = ("exact", "estimate")
EXACT_MAX_NODES = 300_000  # selected inversion: 1.7 s on a 316 x 316 grid; above, "estimate"
FACTOR_MAX_NODES = 200_000  # probes share one factorization up to here
PROBE_RTOL = 1e-10  # relative residual of each probe's solve above FACTOR_MAX_NODES


@dataclass(frozen=True)
class Uncertainty:
    """Error variances of a problem's least-squares estimate, in ``problem.nodes`` order.

    ``gauge`` is ``"min-norm"`` (no anchors: the covariance of the mean-zero estimate) or
    ``"anchored"``; ``error`` is the standard error of each variance (``"estimate"`` only);
    ``nodes``: the problem's node labels, in the same order. On a coupled problem
    ``covariance`` holds each node's ``d x d`` marginal covariance, ``(n, d, d)``, and
    ``variance`` (and ``error``) its diagonal, ``(n, d)``; None otherwise.
    """

    variance: np.ndarray
    method: str
    gauge: str
    anchors: tuple[Hashable, ...]
    seconds: float
    error: np.ndarray | None = None
    probes: int | None = None
    nodes: Sequence[Hashable] = ()
    covariance: np.ndarray | None = None

    @property
    def std(self) -> np.ndarray:
        """Each node's standard deviation of error, ``sqrt(variance)``."""
        return np.sqrt(self.variance)

    def by_label(
        self, nodes: Iterable[Hashable] | None = None, *, std: bool = False
    ) -> dict[Hashable, float]:
        """``{label: variance}`` (``std=True``: standard deviations) by the problem's node
        labels (``nodes`` to name them otherwise, in ``problem.nodes`` order)."""
        labels = self.nodes if nodes is None else list(nodes)
        values = self.std if std else self.variance
        if len(labels) != values.shape[0]:
            raise InvalidProblem(
                f"{len(labels)} labels for {values.shape[0]} nodes; pass the problem's nodes"
            )
        return dict(zip(labels, values.tolist(), strict=True))


def uncertainty(
    problem: Problem,
    method: str = "exact",
    *,
    anchors: Iterable[Hashable] | None = None,
    probes: int = 200,
    seed: int = 0,
) -> Uncertainty:
    """Each node's error variance (module text); ``anchors`` are node labels whose states
    are known (default: the problem's own anchors, if any).

    Examples
    --------
    >>> import relest_opt as ro
    >>> G = ro.graphs.path(4)  # one measurement per edge, noise variance 1
    >>> prob = ro.Problem.from_measurements(G, {(0, 1): 0.1, (1, 2): 0.3, (2, 3): -0.2})
    >>> ro.uncertainty(prob, anchors=[0]).variance.round(6).tolist()  # resistance to node 0
    [0.0, 1.0, 2.0, 3.0]
    """
    if method not in METHODS:
        raise InvalidProblem(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if not isinstance(probes, (int, np.integer)) or isinstance(probes, bool) or probes < 2:
        raise InvalidProblem(f"probes must be an integer >= 2, got {probes!r}")
    anchored = _anchor_indices(problem, anchors)
    if method == "exact" and problem.n > EXACT_MAX_NODES:
        raise InvalidProblem(
            f"method='exact' goes up to {EXACT_MAX_NODES} nodes (this problem has "
            f"{problem.n}); use method='estimate'"
        )
    start = time.perf_counter()
    blocks = None
    if problem.coupled:
        if method == "exact":
            blocks, error, k = _exact_blocks(problem, anchored), None, None
        else:
            blocks, error = _estimate_blocks(problem, anchored, probes, seed)
            k = probes
        variance = np.ascontiguousarray(np.diagonal(blocks, axis1=1, axis2=2))
    elif method == "exact":
        variance, error, k = _exact(problem, anchored), None, None
    else:
        variance, error = _estimate(problem, anchored, probes, seed)
        k = probes
    return Uncertainty(
        variance=variance,
        method=method,
        gauge="anchored" if anchored.size else "min-norm",
        anchors=tuple(problem.nodes[i] for i in anchored),
        seconds=time.perf_counter() - start,
        error=error,
        probes=k,
        nodes=problem.nodes,
        covariance=blocks,
    )


def effective_resistance(problem: Problem, u: Hashable, v: Hashable) -> float:
    """``R(u, v) = (e_u - e_v)^T (C^T W C)^+ (e_u - e_v)``: the variance of the estimated
    difference ``x_v - x_u`` (one solve)."""
    if problem.coupled:
        raise InvalidProblem(
            "a coupled problem's difference x_v - x_u has a d x d covariance, not one "
            "resistance: use ro.quality.covariance(problem, [(u, u), (u, v), (v, v)])"
        )
    i, j = problem.index_of(u), problem.index_of(v)
    if i == j:
        return 0.0
    b = np.zeros(problem.n)
    b[i], b[j] = 1.0, -1.0
    y = _grounded(problem, np.array([], dtype=np.int64)).solve(b)
    return float(y[i] - y[j])


def covariance(
    problem: Problem,
    pairs: Iterable[tuple[Hashable, Hashable]],
    *,
    anchors: Iterable[Hashable] | None = None,
) -> np.ndarray:
    """``Cov(x_u, x_v)`` for each pair (same gauge as :func:`uncertainty`): one solve per
    distinct first node (a coupled problem: the ``d x d`` blocks ``E[x_u x_v^T]``, ``d``
    solves per distinct first node; ``(pairs, d, d)``)."""
    anchored = _anchor_indices(problem, anchors)
    pairs = [(problem.index_of(u), problem.index_of(v)) for u, v in pairs]
    solver = _grounded(problem, anchored)
    if problem.coupled:
        d = problem.dim
        found = {}
        for i in sorted({i for i, _ in pairs}):
            e = np.zeros((problem.n * d, d))
            e[block_rows(np.array([i]), d), np.arange(d)] = 1.0
            found[i] = solver.solve_grounded(e) if anchored.size else solver.solve(centered(e, d))
        return np.array([found[i][j * d : (j + 1) * d].T for i, j in pairs])
    columns = {}
    for i in sorted({i for i, _ in pairs}):
        e = np.zeros(problem.n)
        e[i] = 1.0
        columns[i] = _covariance_column(solver, e, bool(anchored.size))
    return np.array([columns[i][j] for i, j in pairs])


# ---------------------------------------------------------------------- internals
def _grounded(problem: Problem, anchored: np.ndarray) -> GroundedFactorization:
    """``2 L`` factored with the anchors grounded (or, without anchors, its largest-degree
    node): ``solve_grounded`` applies ``G``, a generalized inverse of ``2 L``, which is the
    anchored covariance itself (a coupled problem: the block Laplacian, each grounded node's
    ``d`` rows)."""
    if problem.coupled:
        return BlockGroundedFactorization(
            2.0 * problem.normal.L, problem.dim, anchored if anchored.size else None
        )
    return GroundedFactorization(2.0 * problem.normal.L, anchored if anchored.size else None)


def _covariance_column(solver: GroundedFactorization, e: np.ndarray, anchored: bool) -> np.ndarray:
    if anchored:
        return solver.solve_grounded(e)
    return solver.solve(e - e.mean())  # Sigma e = P G P e


def _exact(problem: Problem, anchored: np.ndarray) -> np.ndarray:
    solver = _grounded(problem, anchored)
    g = np.zeros(problem.n)
    g[solver.keep] = inverse_diagonal(solver.matrix, solver.lu)
    if anchored.size:
        return g
    n = problem.n
    g1 = solver.solve_grounded(np.ones(n))
    return g - 2.0 * g1 / n + g1.sum() / n**2


def _exact_blocks(problem: Problem, anchored: np.ndarray) -> np.ndarray:
    """Each node's ``d x d`` marginal covariance of a coupled problem (module text)."""
    n, d = problem.n, problem.dim
    solver = _grounded(problem, anchored)
    kept = np.ones(n, dtype=bool)
    kept[solver.ground_nodes] = False
    G = np.zeros((n, d, d))
    G[kept] = inverse_blocks(solver.matrix, solver.lu, d)
    if anchored.size:
        return G
    translations = np.tile(np.eye(d), (n, 1))  # 1 (x) I_d: n d x d
    H = solver.solve_grounded(translations).reshape(n, d, d)  # H_i = sum_j G_ij
    S = H.sum(axis=0)
    return G - (H + H.transpose(0, 2, 1)) / n + S / n**2


def _estimate_blocks(
    problem: Problem, anchored: np.ndarray, probes: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each node's ``d x d`` marginal covariance of a coupled problem by random projection:
    ``Sigma_ii ~ mean_t y_t[i] y_t[i]^T`` with ``y_t = Sigma C_b^T q_t``; the standard
    errors of the diagonal."""
    if problem.n > FACTOR_MAX_NODES:
        raise InvalidProblem(
            f"method='estimate' on coupled states goes up to {FACTOR_MAX_NODES} nodes (one "
            f"factorization); this problem has {problem.n}"
        )
    n, d = problem.n, problem.dim
    rng = np.random.default_rng(seed)
    signs = rng.choice((-1.0, 1.0), size=(problem.n_measurements * d, probes))
    rhs = -(problem.least_squares.C.T @ signs)
    solver = _grounded(problem, anchored)
    y = solver.solve_grounded(rhs) if anchored.size else solver.solve(rhs)
    y = y.reshape(n, d, probes)
    blocks = np.einsum("iat,ibt->iab", y, y) / probes
    squares = y**2
    error = squares.std(axis=2, ddof=1) / np.sqrt(probes)
    if anchored.size:
        blocks[anchored], error[anchored] = 0.0, 0.0
    return blocks, error


def _estimate(
    problem: Problem, anchored: np.ndarray, probes: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    signs = rng.choice((-1.0, 1.0), size=(problem.n_measurements, probes))
    # C^T W^1/2 q from the least-squares view, whose rows are w^1/2 (e_src - e_dst)
    rhs = -(problem.least_squares.C.T @ signs)
    y = _solve_many(problem, anchored, rhs)
    squares = y**2
    variance = squares.mean(axis=1)
    error = squares.std(axis=1, ddof=1) / np.sqrt(probes)
    if anchored.size:
        variance[anchored], error[anchored] = 0.0, 0.0
    return variance, error


def _solve_many(problem: Problem, anchored: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``Sigma rhs`` column by column (``(2L)^+`` or the anchored inverse)."""
    if problem.n <= FACTOR_MAX_NODES:
        solver = _grounded(problem, anchored)
        return solver.solve_grounded(rhs) if anchored.size else solver.solve(rhs)
    if anchored.size:
        return _jacobi_cg(problem, rhs, anchored)
    from relest_opt.core.registry import instantiate, is_available

    name = "apxchol-pcg" if is_available("apxchol-pcg") else "cg"
    impl = instantiate(name)
    options = impl.option_schema().merge({"tol": PROBE_RTOL}, problem)
    model = impl.prepare(problem, options)  # one factor or preconditioner for every probe
    columns = []
    for t in range(rhs.shape[1]):
        y, _, ok = impl.iterate(model, rhs[:, t] / 2.0, None, PROBE_RTOL, 100_000)
        if not ok:
            raise SolverFailed(f"a probe's solve by {name} did not reach {PROBE_RTOL:g}")
        columns.append(y - y.mean())
    return np.column_stack(columns)


def _jacobi_cg(problem: Problem, rhs: np.ndarray, anchored: np.ndarray) -> np.ndarray:
    """The anchored probes at scale: Jacobi CG on the reduced system, built once."""
    free = np.setdiff1d(np.arange(problem.n), anchored)
    M = sp.csr_array(2.0 * problem.normal.L)[free][:, free]
    jacobi = sp.diags_array(1.0 / M.diagonal())
    y = np.zeros_like(rhs)
    for t in range(rhs.shape[1]):
        y[free, t], info = spla.cg(M, rhs[free, t], rtol=PROBE_RTOL, maxiter=100_000, M=jacobi)
        if info != 0:
            raise SolverFailed(f"a probe's solve did not reach {PROBE_RTOL:g} (cg info {info})")
    return y


def _anchor_indices(problem: Problem, anchors: Iterable[Hashable] | None) -> np.ndarray:
    if anchors is None:
        return np.array(problem.anchor_index, dtype=np.int64)
    if isinstance(anchors, Mapping):
        anchors = list(anchors)
    try:
        labels = list(anchors)
    except TypeError:
        raise InvalidProblem(
            f"anchors must be a list of node labels, got {type(anchors).__name__}"
        ) from None
    indices = sorted({problem.index_of(label) for label in labels})
    if len(indices) == problem.n:
        raise InvalidProblem("every node is an anchor: there is nothing to estimate")
    return np.array(indices, dtype=np.int64)
