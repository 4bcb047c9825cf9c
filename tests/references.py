"""Independent references for the tests: the weighted incidence system built here from the
measurements (not from the core's views) and numpy's dense least squares on it."""

import numpy as np


def weighted_incidence(problem):
    """Dense ``W^1/2 C`` (row k: ``+w^1/2`` at the head, ``-w^1/2`` at the tail) and
    ``W^1/2 y`` (``(m,)`` or ``(m, d)``)."""
    root = np.sqrt(problem.weights)
    C = np.zeros((problem.n_measurements, problem.n))
    rows = np.arange(problem.n_measurements)
    C[rows, problem.dst], C[rows, problem.src] = root, -root
    y = root * problem.values if problem.values.ndim == 1 else root[:, None] * problem.values
    return C, y


def lstsq(problem):
    """The weighted least-squares estimate: minimum norm, or with the anchors' columns moved
    to the right-hand side on an anchored problem."""
    C, y = weighted_incidence(problem)
    if not problem.anchored:
        return np.linalg.lstsq(C, y, rcond=None)[0]
    known, free = problem.anchor_index, problem.free_index
    x = np.zeros((problem.n, *y.shape[1:]))
    x[known] = problem.anchor_values
    x[free] = np.linalg.lstsq(C[:, free], y - C[:, known] @ x[known], rcond=None)[0]
    return x


def information(problem):
    """``C^T W C``, dense."""
    C, _ = weighted_incidence(problem)
    return C.T @ C


def block_system(problem, informations):
    """Dense whitened block system of coupled vector states, built here from the given
    ``(m, d, d)`` informations one measurement at a time (not from the core's views):
    block row ``k`` is ``U_k`` at the head and ``-U_k`` at the tail (``Omega_k = U_k^T
    U_k``), right-hand side ``U_k y_k``; returns ``(A, b)`` with ``x`` flat, node major."""
    m, d = problem.values.shape
    A = np.zeros((m * d, problem.n * d))
    b = np.zeros(m * d)
    for k in range(m):
        U = np.linalg.cholesky(informations[k]).T
        rows = slice(k * d, (k + 1) * d)
        head, tail = problem.dst[k], problem.src[k]
        A[rows, head * d : (head + 1) * d] += U
        A[rows, tail * d : (tail + 1) * d] -= U
        b[rows] = U @ problem.values[k]
    return A, b


def block_lstsq(problem, informations):
    """The coupled least-squares estimate by numpy's dense lstsq of :func:`block_system`:
    minimum norm (each coordinate's mean 0), or with the anchors' columns moved to the
    right-hand side; ``(n, d)``."""
    A, b = block_system(problem, informations)
    n, d = problem.n, problem.values.shape[1]
    if not problem.anchored:
        x = np.linalg.lstsq(A, b, rcond=None)[0].reshape(n, d)
        return x - x.mean(axis=0)
    known = (problem.anchor_index[:, None] * d + np.arange(d)).ravel()
    free = (problem.free_index[:, None] * d + np.arange(d)).ravel()
    x = np.zeros(n * d)
    x[known] = problem.anchor_values.ravel()
    x[free] = np.linalg.lstsq(A[:, free], b - A[:, known] @ x[known], rcond=None)[0]
    return x.reshape(n, d)
