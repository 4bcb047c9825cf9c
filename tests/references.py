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
