"""Sparse linear algebra on graph Laplacians, shared by solvers and the spectral analysis."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

SAFE_LOW, SAFE_HIGH = 1e-150, 1e150  # squares of numbers in between neither underflow nor overflow
EPS = float(np.finfo(float).eps)
# weight spreads at least this warn at construction (core.problem): the lightest weights then
# vanish in float64 sums with the heaviest, and the error bound (core.certify) says so
PRECISION_SPREAD = 1.0 / EPS


def safe_norm(v: np.ndarray) -> float:
    """``||v||_2`` without underflow or overflow of the squares.

    ``np.linalg.norm`` squares the entries: below about 1e-154 they vanish, above 1e154 they
    overflow, so a residual of tiny or huge data would read 0 or inf. The plain norm is kept
    where it is safe (no extra pass); otherwise the vector is scaled by its largest entry.
    """
    plain = float(np.linalg.norm(v))
    if SAFE_LOW < plain < SAFE_HIGH:
        return plain
    largest = float(np.max(np.abs(v))) if v.size else 0.0
    if largest == 0.0 or not np.isfinite(largest):
        return largest
    return largest * float(np.linalg.norm(v / largest))


class GroundedFactorization:
    """Sparse LU of a connected graph's Laplacian with nodes grounded.

    ``L`` is singular (``L 1 = 0``); removing the rows and columns of ``ground`` (default: the
    node of largest degree, which removes the most nonzeros) leaves a nonsingular matrix,
    :attr:`matrix`, factored once (:attr:`lu`). For ``b`` with ``1^T b = 0``, :meth:`solve`
    returns the minimum-norm solution of ``L x = b``: the grounded solution shifted to zero
    mean, since the solution set is ``x + c 1``. :meth:`solve_grounded` returns the grounded
    solution itself (zeros on the ground): with known nodes as the ground, the anchored one.
    """

    def __init__(self, L: sp.sparray, ground: np.ndarray | None = None) -> None:
        L = sp.csc_array(L)
        self.n = L.shape[0]
        if ground is None:
            ground = np.array([int(np.argmax(L.diagonal()))])
        self.ground = int(ground[0]) if len(ground) == 1 else ground
        kept = np.ones(self.n, dtype=bool)
        kept[ground] = False
        self.keep = np.flatnonzero(kept)  # not setdiff1d: no sort (34 ms at 10^5 nodes)
        self.matrix = L[self.keep][:, self.keep]
        self.lu = spd_lu(self.matrix)

    @property
    def factor_nnz(self) -> int:
        return int(self.lu.L.nnz + self.lu.U.nnz)

    def solve_grounded(self, b: np.ndarray) -> np.ndarray:
        """``x`` with ``x[ground] = 0`` and the kept rows of ``L x = b`` (one or more columns)."""
        b = np.asarray(b, dtype=float)
        x = np.zeros((self.n, *b.shape[1:]))
        x[self.keep] = self.lu.solve(b[self.keep])
        return x

    def solve(self, b: np.ndarray) -> np.ndarray:
        x = self.solve_grounded(b)
        return x - x.mean(axis=0)


def spd_lu(matrix: sp.sparray) -> spla.SuperLU:
    """SuperLU of a symmetric positive definite sparse matrix.

    A symmetric minimum-degree ordering and no off-diagonal pivoting keep the fill low
    (measured on a random 4-regular graph of 2e4 nodes: 19 s against 186 s for the default
    COLAMD ordering with partial pivoting).
    """
    return spla.splu(
        sp.csc_matrix(matrix),
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
