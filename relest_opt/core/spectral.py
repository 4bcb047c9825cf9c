"""Spectral analysis of Sigma_0 and Sigma_eta (paper Sec. IV).

The normalized Laplacian ``Lsym = I - D^-1/2 A D^-1/2`` has eigenvalues
``0 = l_0 < l_1 <= ... <= l_{n-1} <= 2`` and ``F0 = D^-1 A`` has eigenvalues ``1 - l_i``
(eq. 12). Everything the paper derives from the spectrum needs only ``l_1`` and ``l_{n-1}``:

- ``sigma = (l_1 + l_{n-1}) / 2`` and ``eta* = 1 - 1/sigma`` if ``sigma > 1``, else 0 (eq. 22);
- the rate of Sigma_eta, ``r_eta = max_{i>=1} |eta + (1 - eta)(1 - l_i)|``, attained at
  ``l_1`` or ``l_{n-1}`` since it is the modulus of an affine function of ``l``;
- ``r_eta* = (l_{n-1} - l_1) / (l_{n-1} + l_1)`` for ``sigma > 1`` (eq. 23);
- the diameter bound ``r_eta* >= sech(arcosh(n - 1) / (phi - 1))`` (eq. 25).

Eq. (25) rests on the diameter inequality (24), which the paper states for "any non-complete
graph". That inequality (Chung, Faber and Manteuffel) is proven for the combinatorial
Laplacian, whose spectrum is the normalized one scaled by ``d`` only on ``d``-regular graphs;
on non-regular graphs it can fail. The path on 3 nodes has diameter 2, so eq. (25) would give
``r_eta* >= sech(arcosh 2) = 0.5``, yet ``r_eta* = 1/3``. ``rate_lower_bound`` is therefore
given for regular non-complete graphs only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import networkx as nx
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import shortest_path

from relest_opt.core import blocks
from relest_opt.core.errors import InvalidProblem
from relest_opt.core.graph import GraphIndex, is_bipartite, normalized_laplacian
from relest_opt.core.linalg import GroundedFactorization, spd_lu
from relest_opt.core.problem import Problem
from relest_opt.core.problem_like import ProblemLike

DENSE_MAX_NODES = 1000
EXACT_DIAMETER_MAX_NODES = 5000
# Diameter above this multiple of log2(n): a "geometric" graph (clustered spectrum, cheap
# factorization); expanders have diameter of order log(n).
GEOMETRIC_DIAMETER = 4.0


@dataclass(frozen=True)
class SpectralSummary:
    """The spectral facts of Sec. IV for one graph (or one weighted Problem).

    ``diameter`` is exact when ``diameter_exact``; on large graphs it is a lower bound from
    a double BFS sweep, and ``rate_lower_bound`` (eq. 25, increasing in the diameter) is then
    still a valid, weaker bound. ``rate_lower_bound`` is None for the complete graph and for
    non-regular graphs, where eq. (25) does not hold in general (see the module docstring).
    """

    n: int
    lambda_1: float
    lambda_max: float
    sigma: float
    eta_star: float
    rate_sigma0: float
    rate_eta_star: float
    is_bipartite: bool
    diameter: int
    diameter_exact: bool
    rate_lower_bound: float | None
    method: str

    def rate(self, eta: float) -> float:
        """Convergence rate ``r_eta`` of Sigma_eta for this graph (see :func:`rate`)."""
        return rate(self.lambda_1, self.lambda_max, eta)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class SummaryKey:
    """The key of a problem's :func:`spectral_summary` in ``problem.derived``."""

    method: str
    diameter: str


@dataclass(frozen=True)
class BoundsKey:
    """The key of a problem's :func:`spectral_bounds` in ``problem.derived``."""

    rtol: float
    seed: int
    max_steps: int | None


def spectral_summary(
    graph: nx.Graph | ProblemLike, *, method: str = "auto", diameter: str = "auto"
) -> SpectralSummary:
    """Spectral summary of a graph, or of a Problem's (weighted) Laplacian.

    Parameters
    ----------
    graph
        A connected networkx graph, or a Problem (its weighted ``L`` is used, so weighted and
        one-way measurements are accounted for; kept by it), or any
        :class:`~relest_opt.core.problem_like.ProblemLike` that provides its summary (an MPI
        rank's part).
    method
        ``"dense"`` (``eigvalsh``), ``"sparse"`` (Lanczos for ``l_{n-1}``; Lanczos on the
        deflated operator for ``l_1``, with shift-invert by a grounded factorization when
        that does not converge) or ``"auto"`` (dense up to 1000 nodes).
    diameter
        ``"exact"`` (all BFS), ``"bound"`` (double-sweep lower bound) or ``"auto"`` (exact up
        to 5000 nodes).

    Examples
    --------
    >>> import relest_opt as ro
    >>> s = ro.spectral_summary(ro.graphs.complete(36))
    >>> round(s.eta_star, 4), round(s.rate_eta_star, 12)
    (0.0278, 0.0)
    """
    if method not in ("auto", "dense", "sparse"):
        raise InvalidProblem(f"method must be 'auto', 'dense' or 'sparse', got {method!r}")
    if diameter not in ("auto", "exact", "bound"):
        raise InvalidProblem(f"diameter must be 'auto', 'exact' or 'bound', got {diameter!r}")
    if isinstance(graph, ProblemLike) and getattr(graph, "coupled", False):
        problem = graph  # coupled vector states: the block normalized Laplacian's spectrum
        return problem.derived(
            SummaryKey(method, diameter),
            lambda: _block_summary(problem, method, diameter),
            graph=True,
        )
    if isinstance(graph, ProblemLike):  # a problem's: once per (method, diameter), kept
        problem = graph
        return problem.derived(
            SummaryKey(method, diameter),
            lambda: _summary(
                problem.adjacency,
                problem.structure.adjacency,
                problem.is_bipartite,
                method,
                diameter,
            ),
            graph=True,
        )
    hops = GraphIndex.from_networkx(graph).adjacency
    return _summary(hops, hops, is_bipartite(hops), method, diameter)


def _summary(
    adjacency: sp.csr_array, hops: sp.csr_array, bipartite: bool, method: str, diameter: str
) -> SpectralSummary:
    """The summary of the weighted ``adjacency``; ``hops`` (unweighted) gives distances."""
    n = adjacency.shape[0]
    exact = diameter == "exact" or (diameter == "auto" and n <= EXACT_DIAMETER_MAX_NODES)
    phi = _diameter_exact(hops) if exact else _diameter_lower_bound(hops)
    use_dense = method == "dense" or (method == "auto" and n <= DENSE_MAX_NODES)
    if use_dense:
        lam1, lam_max, how = *_dense_extremes(adjacency), "dense"
    else:
        geometric = phi > GEOMETRIC_DIAMETER * math.log2(n)  # not an expander: Lanczos stalls
        lam1, lam_max, how = _sparse_extremes(adjacency, bipartite, geometric)
    lower = diameter_rate_bound(n, phi) if _is_regular(adjacency) else None
    return _from_extremes(n, lam1, lam_max, how, bipartite, phi, exact, lower)


def _from_extremes(
    n: int,
    lam1: float,
    lam_max: float,
    how: str,
    bipartite: bool,
    phi: int,
    exact: bool,
    lower: float | None,
) -> SpectralSummary:
    """Eqs. (22)-(23) from the extreme eigenvalues."""
    sigma = 0.5 * (lam1 + lam_max)
    eta_star = 1.0 - 1.0 / sigma if sigma > 1.0 else 0.0
    return SpectralSummary(
        n=n,
        lambda_1=lam1,
        lambda_max=lam_max,
        sigma=sigma,
        eta_star=eta_star,
        rate_sigma0=rate(lam1, lam_max, 0.0),
        rate_eta_star=rate(lam1, lam_max, eta_star),
        is_bipartite=bipartite,
        diameter=phi,
        diameter_exact=exact,
        rate_lower_bound=lower,
        method=how,
    )


def block_normalized_laplacian(
    L: sp.csr_array, d: int
) -> tuple[sp.csr_array, np.ndarray, np.ndarray]:
    """``M = D_b^-1/2 L_b D_b^-1/2`` of a block Laplacian (``D_b`` its ``d x d`` diagonal
    blocks, the symmetric roots), ``D_b^1/2`` as ``(n, d, d)`` blocks, and the orthonormal
    basis ``(n d, d)`` of ``M``'s null space (the translations, scaled).

    ``M`` is similar to ``D_b^-1 L_b = I - F0`` (eq. 12 with blocks), so ``F0``'s eigenvalues
    are ``1 - l_i``. Its spectrum lies in ``[0, 2]``: ``2 D_b - L_b`` is a sum over the
    measurements of ``[[O, O], [O, O]] / 2 >= 0``; ``l = 2`` (``d`` times) exactly on
    bipartite graphs, where flipping the sign of one side maps ``L_b`` to ``2 D_b - L_b``."""
    up, down = blocks.inverse_square_root(blocks.diagonal_blocks(L, d))
    S = blocks.block_diagonal(down)
    M = sp.csr_array(S @ L @ S)
    M = sp.csr_array(0.5 * (M + M.T))  # the two products round differently: exactly symmetric
    M.sort_indices()
    return M, up, blocks.translations(up)


def _block_summary(problem: ProblemLike, method: str, diameter: str) -> SpectralSummary:
    """The summary of a coupled problem: ``l_1`` is the smallest eigenvalue of
    :func:`block_normalized_laplacian` off its ``d``-dimensional null space (its ``d + 1``-th)
    and ``l_max`` its largest; eqs. (22)-(23) as for scalar states. No diameter bound (eq.
    25 is for scalar regular graphs)."""
    L, d = sp.csr_array(problem.normal.L), problem.dim
    hops = problem.structure.adjacency
    n = hops.shape[0]
    exact = diameter == "exact" or (diameter == "auto" and n <= EXACT_DIAMETER_MAX_NODES)
    phi = _diameter_exact(hops) if exact else _diameter_lower_bound(hops)
    bipartite = problem.is_bipartite
    M, root, kernel = block_normalized_laplacian(L, d)
    if method == "dense" or (method == "auto" and n * d <= DENSE_MAX_NODES):
        values = np.linalg.eigvalsh(M.toarray())
        lam1, lam_max, how = float(values[d]), float(values[-1]), "dense (blocks)"
    else:
        geometric = phi > GEOMETRIC_DIAMETER * math.log2(n)
        lam1, lam_max, how = _block_sparse_extremes(L, d, M, root, kernel, bipartite, geometric)
    return _from_extremes(n, lam1, lam_max, how, bipartite, phi, exact, None)


def _block_sparse_extremes(
    L: sp.csr_array,
    d: int,
    M: sp.csr_array,
    root: np.ndarray,
    kernel: np.ndarray,
    bipartite: bool,
    geometric: bool,
) -> tuple[float, float, str]:
    """:func:`_sparse_extremes` with blocks: Lanczos on ``M`` deflated by its ``d`` null
    vectors, or shift-invert by ``M^+ = D_b^1/2 L_b^+ D_b^1/2`` (a grounded block
    factorization) and ``(2 I - M)^-1 = D_b^1/2 (2 D_b - L_b)^-1 D_b^1/2``."""
    N = M.shape[0]

    def project(v: np.ndarray) -> np.ndarray:
        return v - kernel @ (kernel.T @ v)

    def inverse_max() -> float:
        signless = spd_lu(
            sp.csr_array(2.0 * blocks.block_diagonal(blocks.diagonal_blocks(L, d)) - L)
        )
        return 2.0 - 1.0 / _top(
            _operator(
                N,
                lambda v: blocks.apply_diagonal(
                    root, signless.solve(blocks.apply_diagonal(root, v))
                ),
            )
        )

    def inverse_min() -> float:
        grounded = blocks.BlockGroundedFactorization(L, d)

        def pseudo_inverse(v: np.ndarray) -> np.ndarray:
            y = blocks.apply_diagonal(root, grounded.solve(blocks.apply_diagonal(root, project(v))))
            return project(y)

        return 1.0 / _top(_operator(N, pseudo_inverse))

    deflated = _operator(N, lambda v: M @ v + 2.0 * (kernel @ (kernel.T @ v)))
    return _ends(geometric, bipartite, deflated, M, inverse_min, inverse_max, "sparse blocks")


def _is_regular(adjacency: sp.csr_array) -> bool:
    """Every node has the same degree and every edge the same weight."""
    degrees = np.asarray(adjacency.sum(axis=1)).ravel()
    return bool(np.ptp(degrees) <= 1e-12 * degrees.max() and np.ptp(adjacency.data) <= 1e-12)


def rate(lambda_1: float, lambda_max: float, eta: float) -> float:
    """``r_eta``: the largest ``|eigenvalue|`` of ``F_eta`` other than 1 (Sec. IV-B).

    The eigenvalues are ``eta + (1 - eta)(1 - l_i)``, affine in ``l_i``, so the largest modulus
    over ``i >= 1`` sits at ``l_1`` or ``l_{n-1}``.
    """
    return max(
        abs(eta + (1.0 - eta) * (1.0 - lambda_1)),
        abs(eta + (1.0 - eta) * (1.0 - lambda_max)),
    )


def diameter_rate_bound(n: int, diameter: int) -> float | None:
    """``sech(arcosh(n - 1) / (phi - 1))``, eq. (25); None where undefined (``phi <= 1``).

    A lower bound on ``r_eta*`` for regular graphs only (see the module docstring).
    """
    if diameter <= 1 or n <= 2:
        return None
    return 1.0 / math.cosh(math.acosh(n - 1) / (diameter - 1))


def ring_closed_form(n: int, asymptotic: bool = False) -> dict[str, float]:
    """Table I: ``lambda_1, lambda_max, sigma, eta_star, rate_eta_star`` of the ring ``C_n``.

    With ``theta = pi / (2n)``, ``s = sin(theta)``, ``c = cos(theta)``; ``asymptotic=True``
    gives the table's ``n -> infinity`` columns instead of the exact values.
    """
    if not isinstance(n, int) or n < 3:
        raise InvalidProblem(f"ring needs an integer n >= 3, got {n!r}")
    odd = n % 2 == 1
    if asymptotic:
        p2, n2 = math.pi**2, float(n) ** 2
        return {
            "lambda_1": 2 * p2 / n2,
            "lambda_max": 2 - p2 / (2 * n2) if odd else 2.0,
            "sigma": 1 + 3 * p2 / (4 * n2) if odd else 1 + p2 / n2,
            "eta_star": 0.75 * p2 / (p2 + n2) if odd else p2 / (p2 + n2),
            "rate_eta_star": (n2 - p2) / (n2 + p2),
        }
    theta = math.pi / (2 * n)
    s2, c2 = math.sin(theta) ** 2, math.cos(theta) ** 2
    if odd:
        return {
            "lambda_1": 8 * s2 * c2,
            "lambda_max": 2 * c2,
            "sigma": c2 + 4 * s2 * c2,
            "eta_star": (4 * s2 * c2 - s2) / (4 * s2 * c2 + c2),
            "rate_eta_star": (1 - 4 * s2) / (1 + 4 * s2),
        }
    return {
        "lambda_1": 8 * s2 * c2,
        "lambda_max": 2.0,
        "sigma": 1 + 4 * s2 * c2,
        "eta_star": 4 * s2 * c2 / (1 + 4 * s2 * c2),
        "rate_eta_star": (1 - 4 * s2 * c2) / (1 + 4 * s2 * c2),
    }


# ---------------------------------------------------------------------- eigenvalues
def _dense_extremes(adjacency: sp.csr_array) -> tuple[float, float]:
    values = np.linalg.eigvalsh(normalized_laplacian(adjacency).toarray())
    return float(values[1]), float(values[-1])


def _sparse_extremes(
    adjacency: sp.csr_array, bipartite: bool, geometric: bool
) -> tuple[float, float, str]:
    """``l_1`` and ``l_{n-1}`` by Lanczos or by shift-invert.

    Small-diameter graphs (expanders) have well-separated extreme eigenvalues, which Lanczos
    finds in a few restarts, and expensive sparse factorizations. Large-diameter
    (``geometric``) graphs such as rings, grids and paths have clustered spectra, on which
    Lanczos stalls, and cheap factorizations. So geometric graphs go straight to shift-invert,
    the others try Lanczos first with a bounded budget and fall back to shift-invert.
    Shift-invert takes the largest eigenvalue of an inverse: ``Lsym^+`` gives ``1 / l_1``, and
    ``(2 I - Lsym)^-1 = (D^-1/2 (D + A) D^-1/2)^-1`` gives ``1 / (2 - l_{n-1})``; ``D + A`` is
    definite unless the graph is bipartite, and then ``l_{n-1} = 2`` exactly (Fact 1).
    """
    lsym = normalized_laplacian(adjacency)
    n = lsym.shape[0]
    degrees = np.asarray(adjacency.sum(axis=1)).ravel()
    root = np.sqrt(degrees)
    v0 = root / np.linalg.norm(root)  # spans the kernel of Lsym

    def inverse_max() -> float:
        signless = spd_lu(sp.diags_array(degrees) + adjacency)
        return 2.0 - 1.0 / _top(_operator(n, lambda v: root * signless.solve(root * v)))

    def inverse_min() -> float:
        grounded = GroundedFactorization(sp.diags_array(degrees) - adjacency)

        def pseudo_inverse(v: np.ndarray) -> np.ndarray:
            y = root * grounded.solve(root * (v - v0 * (v0 @ v)))
            return y - v0 * (v0 @ y)

        return 1.0 / _top(_operator(n, pseudo_inverse))

    # Moving the kernel to eigenvalue 2 makes l_1 the smallest eigenvalue of the deflated map.
    deflated = _operator(n, lambda v: lsym @ v + 2.0 * v0 * (v0 @ v))
    return _ends(geometric, bipartite, deflated, lsym, inverse_min, inverse_max, "sparse")


def _ends(
    geometric: bool,
    bipartite: bool,
    deflated: Any,
    operator: Any,
    inverse_min: Callable[[], float],
    inverse_max: Callable[[], float],
    kind: str,
) -> tuple[float, float, str]:
    """``l_1`` (the smallest eigenvalue of ``deflated``, the kernel moved to 2) and
    ``l_max`` (the largest of ``operator``; 2 exactly on a bipartite graph), each by Lanczos
    or its shift-invert fallback (:func:`_first_of`), and how each was found."""
    lam1, how1 = _first_of(geometric, lambda: _lanczos(deflated, "SA"), inverse_min)
    if bipartite:
        lam_max, how_max = 2.0, "exact"
    else:
        lam_max, how_max = _first_of(geometric, lambda: _lanczos(operator, "LA"), inverse_max)
    return lam1, lam_max, f"{kind} (l_1: {how1}, l_max: {how_max})"


def _first_of(
    geometric: bool, lanczos: Callable[[], float | None], inverse: Callable[[], float]
) -> tuple[float, str]:
    if not geometric:
        value = lanczos()
        if value is not None:
            return value, "lanczos"
    return inverse(), "shift-invert"


LANCZOS_VECTORS = 64
LANCZOS_RESTARTS = 100
LANCZOS_TOL = 1e-12


def _lanczos(operator: Any, which: str) -> float | None:
    n = operator.shape[0]
    try:
        value = spla.eigsh(
            operator,
            k=1,
            which=which,
            ncv=min(n - 1, LANCZOS_VECTORS),
            maxiter=LANCZOS_RESTARTS,
            tol=LANCZOS_TOL,
            return_eigenvectors=False,
        )
    except spla.ArpackNoConvergence:
        return None
    return float(value[0])


def _top(operator: spla.LinearOperator) -> float:
    return float(spla.eigsh(operator, k=1, which="LA", return_eigenvectors=False)[0])


def _operator(n: int, matvec: Any) -> spla.LinearOperator:
    return spla.LinearOperator((n, n), matvec=matvec, dtype=float)


# ---------------------------------------------------------------------- diameter
def _diameter_exact(adjacency: sp.csr_array, chunk: int = 256) -> int:
    n = adjacency.shape[0]
    longest = 0
    for start in range(0, n, chunk):
        sources = np.arange(start, min(n, start + chunk))
        dist = shortest_path(adjacency, unweighted=True, directed=False, indices=sources)
        longest = max(longest, int(dist.max()))
    return longest


def _diameter_lower_bound(adjacency: sp.csr_array) -> int:
    """Double sweep: the eccentricity of the node farthest from node 0 bounds the diameter."""
    first = shortest_path(adjacency, unweighted=True, directed=False, indices=0)
    far = int(np.argmax(first))
    second = shortest_path(adjacency, unweighted=True, directed=False, indices=far)
    return int(second.max())


# ---------------------------------------------------------------------- cheap bounds
BOUNDS_RTOL = 0.2  # relative Ritz residual at which spectral_bounds stops (measured below)
BOUNDS_CHECK_EVERY = 5
BOUNDS_SEED = 0


@dataclass(frozen=True)
class SpectralBounds:
    """Estimated bounds ``lambda_1 <= l_1`` and ``lambda_max >= l_{n-1}`` of ``Lsym``, from a
    short Lanczos run (:func:`spectral_bounds`); ``ritz_*`` are the extreme Ritz values and
    ``residual_*`` their residual norms (an eigenvalue lies within each of its Ritz value)."""

    lambda_1: float
    lambda_max: float
    ritz_1: float
    ritz_max: float
    residual_1: float
    residual_max: float
    steps: int
    method: str
    converged: bool = True

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def spectral_bounds(
    problem: ProblemLike,
    *,
    rtol: float = BOUNDS_RTOL,
    seed: int = BOUNDS_SEED,
    max_steps: int | None = None,
) -> SpectralBounds:
    """Bounds on ``l_1`` and ``l_{n-1}`` of the normalized Laplacian at the cost of a few
    mat-vecs: what the accelerated schemes need to set their parameters (eq. 12's spectrum).

    Plain Lanczos (three-term recurrence, no reorthogonalization; each vector kept orthogonal
    to the kernel ``D^1/2 1``) from a seeded random start, stopped when both extreme Ritz
    values ``theta`` have residual norms ``r <= rtol theta`` (Paige's estimate
    ``beta_k |s_k|``, checked every 10 steps). Since ``[theta - r, theta + r]`` holds an
    eigenvalue and the extreme Ritz values converge to the extreme eigenvalues first,
    ``lambda_max = min(2, theta_max + r_max)`` (2 exactly on bipartite graphs, eq. 12), and
    ``lambda_1 = theta_1 - min(r_1, r_1^2 / (theta_2 - theta_1))`` (Kato-Temple with the next
    Ritz value as the gap: an estimate, possibly a few percent above ``l_1``). Up to
    300 nodes the exact (dense) values are used. ``max_steps`` stops earlier, with
    ``converged=False`` (then ``theta_1 >= l_1`` is all that is known: a probe, see ``auto``).
    Works on ``problem.normal.L`` (``D^-1/2 L D^-1/2`` is ``Lsym``): no other view is built.

    Measured (one thread): a 10^5-node random 4-regular graph, 15 steps in 0.03 s (exact
    values: 22 s), bounds [1.015 l_1, 1.007 l_max]; a 316 x 316 grid, 785 steps in 0.8 s
    (exact: 1.6 s), [0.98 l_1, 2] (``docs/design.md``, "Cheap spectral set-up"). Not a
    certificate: the error bound of the core never
    uses these values. Kept on the problem (``problem.derived``), which may provide them
    instead (an MPI rank's part computes them over the ranks).

    Examples
    --------
    >>> import relest_opt as ro
    >>> from relest_opt.graphs import index_from_spec
    >>> prob = ro.Problem.simulate(index_from_spec("grid:60:60"), seed=0)
    >>> b, s = ro.spectral_bounds(prob), ro.spectral_summary(prob)
    >>> bool(b.lambda_1 <= s.lambda_1 <= 1.3 * b.lambda_1 and b.lambda_max == 2.0)
    True
    """
    if not 0.0 < rtol < 1.0:
        raise InvalidProblem(f"spectral_bounds: rtol must be in (0, 1), got {rtol!r}")
    return problem.derived(
        BoundsKey(rtol, seed, max_steps),
        lambda: _bounds(problem, rtol, seed, max_steps),
        graph=True,
    )


BOUNDS_REFINED_RTOL = 0.05  # ... and below this, unless refining costs more than it saves
_DESIGN_DIGITS = math.log(2.0 / 1e-10)  # the schemes' default tol, for the cost estimate


BOUNDS_SETTLED = 1e-3  # theta_1 moved less than this (relative) over the last check: settled
BOUNDS_SETTLED_MARGIN = 0.02


def _correction(r1: float, gap: float, t1: float = 0.0, settled: bool = False) -> float:
    """How far below ``theta_1`` the estimate of ``l_1`` goes: Kato-Temple with the next Ritz
    value as the gap, ``l_1 >= t1 - r1^2 / (t2 - t1)`` when ``t2`` bounds ``l_2`` from below
    (``t2 >= l_2`` by interlacing makes it an estimate); on a cluster of small eigenvalues
    (chimeras: the gap is tiny) a Ritz value that has settled gets a 2% margin instead."""
    correction = min(r1, r1 * r1 / gap) if gap > 0.0 else r1
    return min(correction, BOUNDS_SETTLED_MARGIN * t1) if settled else correction


def _enough(t1: float, r1: float, gap: float, tm: float, steps: int, settled: bool) -> bool:
    """Stop refining ``l_1`` once its correction is within ``BOUNDS_REFINED_RTOL``, or once the
    run it designs (``sqrt(kappa) / 2 ln(2 / tol)`` steps of an accelerated scheme) is no
    longer than three times the steps taken: a wider interval then costs less than refining
    (the expander's case: 15 steps for a 50-step run)."""
    correction = _correction(r1, gap, t1, settled)
    if correction <= BOUNDS_REFINED_RTOL * t1:
        return True
    return 0.5 * math.sqrt(tm / (t1 - correction)) * _DESIGN_DIGITS <= 3 * steps


BOUNDS_DENSE_MAX_NODES = 300  # dense eigvalsh below: ~10 ms (at 1000 nodes it takes 0.2 s)


def _bounds(problem: Problem, rtol: float, seed: int, max_steps: int | None) -> SpectralBounds:
    if problem.n <= BOUNDS_DENSE_MAX_NODES:
        s = spectral_summary(problem)
        return SpectralBounds(
            s.lambda_1, s.lambda_max, s.lambda_1, s.lambda_max, 0.0, 0.0, 0, "exact (dense)"
        )
    L = sp.csr_array(problem.normal.L)
    n = L.shape[0]
    if getattr(problem, "coupled", False):  # M = D_b^-1/2 L_b D_b^-1/2, its d null vectors
        M, _, kernel = block_normalized_laplacian(L, problem.dim)
        start = np.random.default_rng(seed).standard_normal(n)
        bipartite = problem.__dict__.get("is_bipartite", False)
        return lanczos_bounds(
            M.dot, np.dot, L.diagonal(), start, n, bipartite, rtol, max_steps, kernel=kernel
        )
    degrees = L.diagonal()
    scale = 1.0 / np.sqrt(degrees)
    rows = np.repeat(np.arange(n), np.diff(L.indptr))
    # M = D^-1/2 L D^-1/2 = Lsym (eq. 12): one mat-vec per step
    M = sp.csr_array((L.data * scale[rows] * scale[L.indices], L.indices, L.indptr), shape=(n, n))
    start = np.random.default_rng(seed).standard_normal(n)
    bipartite = problem.__dict__.get("is_bipartite", False)  # used if known, not computed
    return lanczos_bounds(M.dot, np.dot, degrees, start, n, bipartite, rtol, max_steps)


def lanczos_bounds(
    matvec: Callable[[np.ndarray], np.ndarray],
    dot: Callable[[np.ndarray, np.ndarray], float],
    degrees: np.ndarray,
    start: np.ndarray,
    n: int,
    bipartite: bool,
    rtol: float = BOUNDS_RTOL,
    max_steps: int | None = None,
    kernel: np.ndarray | None = None,
) -> SpectralBounds:
    """The Lanczos run of :func:`spectral_bounds` on ``Lsym``, given its mat-vec, the inner
    product and the degrees and start vector of the same rows: one process holds every row,
    or each MPI rank its own (``relest_opt.parallel.mpi``: ``matvec`` does the halo exchange,
    ``dot`` an allreduce), and every rank then takes the same steps and the same bounds.
    ``kernel``: an orthonormal basis of the null space to deflate instead of ``D^1/2 1``
    (coupled states: the ``d`` columns of :func:`block_normalized_laplacian`; one
    process)."""
    from scipy.linalg import eigh_tridiagonal

    if kernel is None:
        root = np.sqrt(degrees)
        v0 = root / math.sqrt(dot(root, root))  # M v0 = 0

        def deflate(w: np.ndarray) -> None:
            w -= dot(v0, w) * v0

    else:

        def deflate(w: np.ndarray) -> None:
            w -= kernel @ (kernel.T @ w)

    q = start.copy()
    deflate(q)
    q /= math.sqrt(dot(q, q))
    previous = np.zeros_like(q)
    alphas: list[float] = []
    betas: list[float] = []
    beta, k, t1_before = 0.0, 0, math.inf
    while True:
        k += 1
        w = matvec(q)
        deflate(w)  # round-off would bring the kernel (eigenvalue 0) back
        alpha = float(dot(q, w))
        w -= alpha * q
        w -= beta * previous
        alphas.append(alpha)
        beta = math.sqrt(dot(w, w))
        last = beta <= 1e-14 or k >= n - 1 or k == max_steps
        # checks every 5 steps, then every k/16: a check costs O(k), so the run stays O(k)
        if last or k % max(BOUNDS_CHECK_EVERY, k // 16 // BOUNDS_CHECK_EVERY * 5) == 0:
            d, e = np.array(alphas), np.array(betas)
            low, s1 = eigh_tridiagonal(d, e, select="i", select_range=(0, min(1, k - 1)))
            (tm,), sm = eigh_tridiagonal(d, e, select="i", select_range=(k - 1, k - 1))
            t1, r1, rm = low[0], beta * abs(s1[-1, 0]), beta * abs(sm[-1, 0])
            gap = low[1] - t1 if len(low) > 1 else 0.0
            settled = t1_before - t1 <= BOUNDS_SETTLED * t1
            t1_before = t1
            if last or (
                r1 <= rtol * t1 and rm <= rtol * tm and _enough(t1, r1, gap, tm, k, settled)
            ):
                break
        betas.append(beta)
        previous, q = q, w / beta
    lower = t1 - _correction(r1, gap, t1, settled)
    lower = lower if lower > 0.5 * t1 else 0.5 * t1  # the latter only if it never converged
    upper = 2.0 if bipartite else min(2.0, tm + rm)
    converged = beta <= 1e-14 or (r1 <= rtol * t1 and rm <= rtol * tm)
    return SpectralBounds(lower, upper, t1, tm, r1, rm, k, f"lanczos ({k} steps)", converged)
