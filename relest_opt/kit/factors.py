"""For adapters to frameworks whose Python API takes one factor (or residual block, or edge)
at a time: GTSAM, Ceres, g2o."""

from __future__ import annotations

from collections.abc import Iterator

from relest_opt.core.problem import Problem


def measurements(problem: Problem) -> Iterator[tuple[int, int, float, float]]:
    """``(i, j, value, weight)`` per measured pair, as plain Python numbers: node ``i``
    measured ``x_j - x_i`` as ``value`` with inverse variance ``weight``."""
    return zip(
        problem.src.tolist(),
        problem.dst.tolist(),
        problem.values.tolist(),
        problem.weights.tolist(),
        strict=True,
    )
