"""Coupled vector states: a d x d information matrix per measurement (``docs/design.md``,
"Coupled vector states").

Measurement ``k`` of ``x_dst - x_src`` in ``R^d`` (``d = 2, 3``) with a symmetric positive
definite information ``Omega_k`` (the inverse of its noise covariance) costs

    phi(x) = 1/2 sum_k (x_dst - x_src - y_k)^T Omega_k (x_dst - x_src - y_k),

so the normal equations are ``2 L_b x = x~`` on the flat vector ``x.reshape(-1)`` (node
major: node ``i``'s coordinates are rows ``i d .. i d + d - 1``) with the block Laplacian

    L_b = 1/2 sum_k A_k^T Omega_k A_k,   A_k = (e_dst - e_src)^T (x) I_d,
    x~  = sum_k A_k^T Omega_k y_k,

the scalar ``L = 1/2 C^T W C`` and ``x~`` of eq. (4) with every weight ``w_k`` replaced by
the block ``Omega_k``. Its null space is the d constant vectors (the translations) on a
connected graph: ``x^T L_b x = 0`` forces every difference ``x_dst - x_src`` to 0.

Everything here is vectorised over the measurements (no Python loop over edges or nodes):
the blocks' eigenvalues (:func:`split_information`), the assembly (:func:`block_laplacian`,
:func:`block_rhs`), the whitening (:func:`block_incidence`), the block diagonal and its
inverse (block Jacobi), and a grounded factorization of ``L_b``
(:class:`BlockGroundedFactorization`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from relest_opt.core.errors import InvalidProblem
from relest_opt.core.linalg import SAFE_HIGH, SAFE_LOW, GroundedFactorization

SYMMETRY_TOL = 1e-9  # |Omega - Omega^T| / max |Omega| accepted (then symmetrised)


def split_information(
    information: np.ndarray, m: int, d: int
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Check ``(m, d, d)`` informations and split them: ``(weights, information, high)``.

    ``weights`` are the smallest eigenvalues ``lambda_min(Omega_k)`` (so ``Omega_k >= w_k
    I``: the isotropic lower bound the scalar views of the graph use), ``high`` the largest;
    ``information`` is the symmetrised ``(Omega + Omega^T) / 2``, or None where every
    ``Omega_k`` is exactly ``w_k I`` (isotropic: the coordinates decouple, and the problem
    stays on the per-coordinate path with ``weights = w``). Refuses non-finite, asymmetric,
    not positive definite or unrepresentable blocks, naming the first."""
    if information.shape != (m, d, d):
        raise InvalidProblem(
            f"weights has shape {information.shape}; give one weight per measurement, shape "
            f"({m},), or one {d} x {d} information matrix per measurement, shape ({m}, {d}, {d})"
        )
    flat = information.reshape(m, -1)
    bad = np.flatnonzero(~np.all(np.isfinite(flat), axis=1))
    if bad.size:
        raise InvalidProblem(
            f"information matrix {bad[0]} has NaN or infinite entries ({bad.size} such)"
        )
    size = np.abs(flat).max(axis=1)
    asymmetry = np.abs(information - information.transpose(0, 2, 1)).reshape(m, -1).max(axis=1)
    bad = np.flatnonzero(asymmetry > SYMMETRY_TOL * size)
    if bad.size:
        raise InvalidProblem(
            f"information matrix {bad[0]} is not symmetric (|Omega - Omega^T| = "
            f"{asymmetry[bad[0]]:.2e}; {bad.size} such): an information is the inverse of a "
            "covariance"
        )
    symmetric = 0.5 * (information + information.transpose(0, 2, 1))
    eigen = np.linalg.eigvalsh(symmetric)
    low, high = eigen[:, 0], eigen[:, -1]
    bad = np.flatnonzero(~(low > 0))
    if bad.size:
        raise InvalidProblem(
            f"information matrix {bad[0]} is not positive definite (smallest eigenvalue "
            f"{low[bad[0]]:.3g}; {bad.size} such): each must be the inverse of a covariance"
        )
    bad = np.flatnonzero((low < SAFE_LOW) | (high > SAFE_HIGH))
    if bad.size:
        raise InvalidProblem(
            f"information matrix {bad[0]} has eigenvalues {low[bad[0]]:.3g}..{high[bad[0]]:.3g}"
            f", outside [{SAFE_LOW:g}, {SAFE_HIGH:g}] ({bad.size} such): float64 cannot square "
            "them; rescale the data"
        )
    diagonal = symmetric[:, np.arange(d), np.arange(d)]
    off = symmetric.copy()
    off[:, np.arange(d), np.arange(d)] = 0.0
    if not np.any(off) and np.all(diagonal == diagonal[:, :1]):
        return np.ascontiguousarray(diagonal[:, 0]), None, diagonal[:, 0].copy()
    return low, symmetric, high


def block_rows(nodes: np.ndarray, d: int) -> np.ndarray:
    """The flat rows of ``nodes`` (node ``i``: ``i d .. i d + d - 1``), node by node."""
    return (np.asarray(nodes, dtype=np.int64)[:, None] * d + np.arange(d)).ravel()


def block_laplacian(
    n: int, src: np.ndarray, dst: np.ndarray, information: np.ndarray
) -> sp.csr_array:
    """``L_b = 1/2 sum_k A_k^T Omega_k A_k`` (module text), ``n d x n d``, assembled in one
    COO pass (duplicates summed). Every node's diagonal block is stored whole, explicit zeros
    included, so the factor's pattern holds the marginal blocks
    (:func:`relest_opt.quality.selected_inverse.inverse_blocks`)."""
    d = information.shape[1]
    half = 0.5 * information
    heads = np.stack([src, dst, src, dst], axis=1)  # (s, s), (t, t), (s, t), (t, s)
    tails = np.stack([src, dst, dst, src], axis=1)
    data = np.stack([half, half, -half, -half], axis=1)  # (m, 4, d, d)
    a = np.arange(d)
    rows = heads[:, :, None, None] * d + a[None, None, :, None]
    cols = tails[:, :, None, None] * d + a[None, None, None, :]
    rows, cols = np.broadcast_arrays(rows, cols)
    size = n * d
    upper = rows <= cols  # one triangle summed, then mirrored: exactly symmetric (the sum of
    # duplicates is made in an unspecified order, so summing both triangles is not)
    summed = sp.coo_array((data[upper], (rows[upper], cols[upper])), shape=(size, size)).tocsr()
    summed.sum_duplicates()
    triangle = summed.tocoo()
    off = triangle.row != triangle.col
    L = sp.coo_array(
        (
            np.concatenate([triangle.data, triangle.data[off]]),
            (
                np.concatenate([triangle.row, triangle.col[off]]),
                np.concatenate([triangle.col, triangle.row[off]]),
            ),
        ),
        shape=(size, size),
    ).tocsr()
    L.sort_indices()
    return sp.csr_array(L)


def apply_blocks(information: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Omega_k v_k`` for every measurement: ``(m, d)``."""
    return np.einsum("kab,kb->ka", information, v)


def signed_block_sum(n: int, src: np.ndarray, dst: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """``sum_k (e_dst - e_src) (x) flow_k``, flat ``(n d,)``: one ``bincount`` per
    coordinate."""
    d = flow.shape[1]
    total = np.empty((n, d))
    for c in range(d):  # d = 2 or 3 columns, each vectorised over the measurements
        total[:, c] = np.bincount(dst, flow[:, c], n) - np.bincount(src, flow[:, c], n)
    return total.ravel()


def block_rhs(
    n: int, src: np.ndarray, dst: np.ndarray, information: np.ndarray, values: np.ndarray
) -> np.ndarray:
    """``x~ = sum_k A_k^T Omega_k y_k``, flat (module text)."""
    return signed_block_sum(n, src, dst, apply_blocks(information, values))


def whitening(information: np.ndarray) -> np.ndarray:
    """``U_k`` upper triangular with ``Omega_k = U_k^T U_k`` (Cholesky), ``(m, d, d)``: the
    whitened residual of measurement ``k`` is ``U_k (x_dst - x_src - y_k)``."""
    return np.linalg.cholesky(information).transpose(0, 2, 1)


def block_incidence(n: int, src: np.ndarray, dst: np.ndarray, whitened: np.ndarray) -> sp.csr_array:
    """``C_b`` (``m d x n d``) whose block row ``k`` is ``U_k`` at ``src`` and ``-U_k`` at
    ``dst``: ``C_b^T C_b = 2 L_b``, and ``min 1/2 ||C_b x + y_b||^2`` with ``y_b = U_k y_k``
    is the least-squares view (the scalar ``C``'s sign convention)."""
    m, d, _ = whitened.shape
    a = np.arange(d)
    shape = (m, d, d)
    rows = np.broadcast_to((np.arange(m)[:, None] * d + a)[:, :, None], shape)
    at_src = np.broadcast_to((src[:, None] * d + a)[:, None, :], shape)
    at_dst = np.broadcast_to((dst[:, None] * d + a)[:, None, :], shape)
    data = np.concatenate([whitened.ravel(), -whitened.ravel()])
    rows = np.concatenate([rows.ravel(), rows.ravel()])
    cols = np.concatenate([at_src.ravel(), at_dst.ravel()])
    C = sp.coo_array((data, (rows, cols)), shape=(m * d, n * d)).tocsr()
    C.sort_indices()
    return sp.csr_array(C)


def diagonal_blocks(L: sp.sparray, d: int) -> np.ndarray:
    """The ``d x d`` diagonal blocks of a block matrix, ``(N / d, d, d)``."""
    coo = sp.coo_array(L)
    row, col = coo.row.astype(np.int64), coo.col.astype(np.int64)
    inside = row // d == col // d
    blocks = np.zeros((L.shape[0] // d, d, d))
    np.add.at(blocks, (row[inside] // d, row[inside] % d, col[inside] % d), coo.data[inside])
    return blocks


def block_jacobi(L: sp.sparray, d: int) -> sp.csr_array:
    """The inverse of ``L``'s ``d x d`` diagonal blocks as a block diagonal sparse matrix:
    the block-Jacobi preconditioner (each node inverts its own ``d x d`` block)."""
    inverse = np.linalg.inv(diagonal_blocks(L, d))
    N = inverse.shape[0]
    inverse = 0.5 * (inverse + inverse.transpose(0, 2, 1))
    return sp.csr_array(sp.bsr_array((inverse, np.arange(N), np.arange(N + 1)), shape=L.shape))


def centered(v: np.ndarray, d: int) -> np.ndarray:
    """``v`` (flat, node major, or ``(n d, k)``) with each coordinate's mean over the nodes
    removed: the orthogonal projection onto the range of ``L_b`` (off the translations)."""
    shaped = v.reshape(-1, d, *v.shape[1:])
    return (shaped - shaped.mean(axis=0)).reshape(v.shape)


class BlockGroundedFactorization(GroundedFactorization):
    """Sparse LU of a block Laplacian ``L_b`` with one node's ``d`` rows grounded (the node
    of largest diagonal block trace; or the given nodes, e.g. the anchors).

    :meth:`solve` returns the minimum-norm solution of ``L_b x = b`` for ``b`` in the range
    (every coordinate summing to 0): the grounded solution with each coordinate's mean
    removed, since the solutions are ``x`` plus a translation."""

    def __init__(self, L: sp.sparray, d: int, ground: np.ndarray | None = None) -> None:
        if ground is None:
            trace = L.diagonal().reshape(-1, d).sum(axis=1)
            ground = np.array([int(np.argmax(trace))])
        self.dim = d
        self.ground_nodes = np.asarray(ground, dtype=np.int64)
        super().__init__(L, block_rows(self.ground_nodes, d))

    def solve(self, b: np.ndarray) -> np.ndarray:
        return centered(self.solve_grounded(b), self.dim)


def block_diagonal(blocks: np.ndarray) -> sp.csr_array:
    """The ``(N, d, d)`` stack as one block diagonal sparse matrix (BSR, no Python loop)."""
    N, d, _ = blocks.shape
    return sp.csr_array(sp.bsr_array((blocks, np.arange(N), np.arange(N + 1)), shape=(N * d,) * 2))


def apply_diagonal(blocks: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``blocks_i v_i`` for every node of the flat ``v``, flat: a block diagonal mat-vec."""
    n, d, _ = blocks.shape
    return np.einsum("iab,ib->ia", blocks, v.reshape(n, d)).reshape(-1)


def block_distributed(L: sp.csr_array, d: int) -> tuple[np.ndarray, np.ndarray, sp.csr_array]:
    """The block form of the paper's ``F0 = D^-1 A`` (eq. 8) from ``L_b = D_b - A_b``:
    ``(D_b, D_b^-1, F0)`` with ``D_b`` the ``(n, d, d)`` diagonal blocks of ``L_b`` (each
    node's block degree: half the sum of its incident informations) and ``A_b`` the
    off-diagonal blocks of ``-L_b`` (the block adjacency). ``F0`` has no diagonal blocks, as
    the scalar one has no diagonal; ``D_b^-1`` by ``np.linalg.inv`` on the stack,
    symmetrised."""
    degrees = diagonal_blocks(L, d)
    inverse = np.linalg.inv(degrees)
    inverse = 0.5 * (inverse + inverse.transpose(0, 2, 1))
    coo = sp.coo_array(L)
    off = coo.row // d != coo.col // d
    size = L.shape[0]
    A = sp.coo_array((-coo.data[off], (coo.row[off], coo.col[off])), shape=(size, size)).tocsr()
    F0 = sp.csr_array(block_diagonal(inverse) @ A)
    F0.sort_indices()
    return degrees, inverse, F0


def inverse_square_root(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(B^1/2, B^-1/2)`` of each symmetric positive definite block, by ``eigh`` on the
    stack: the symmetric roots that make ``D_b^-1/2 L_b D_b^-1/2`` symmetric."""
    values, vectors = np.linalg.eigh(blocks)
    root = np.sqrt(values)
    up = np.einsum("iab,ib,icb->iac", vectors, root, vectors)
    down = np.einsum("iab,ib,icb->iac", vectors, 1.0 / root, vectors)
    return up, down


def translations(root: np.ndarray) -> np.ndarray:
    """An orthonormal basis ``(n d, d)`` of the null space of the block normalized Laplacian
    ``D_b^-1/2 L_b D_b^-1/2``: ``D_b^1/2 (1 (x) I_d)`` (the translations, scaled), orthonormalised;
    ``root`` holds the blocks of ``D_b^1/2``."""
    n, d, _ = root.shape
    basis = root.reshape(n * d, d)  # column c, node i: D_i^1/2 e_c
    return np.linalg.qr(basis)[0]
