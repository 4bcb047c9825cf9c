"""Gauge-aware comparison of two estimates (``docs/design.md``, "The gauge").

The cost is unchanged by ``x -> x + c 1``, so two correct solvers may return estimates that
differ by a constant. :func:`agreement` compares them after removing each one's mean (the
least-squares best constant; on an anchored problem, which has no gauge, nothing is removed),
reports that constant as ``gauge_offset``, and explains it: a
distributed scheme keeps its degree-weighted mean ``d^T x / 1^T d`` at the start's, so from
``x(0) = 0`` it differs from the minimum-norm solution by ``d^T x* / 1^T d`` on every
non-regular graph. That offset is a property of the scheme, not a disagreement.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from relest_opt.core.interface import Solution
from relest_opt.core.problem import Problem

DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-9


@dataclass(frozen=True)
class Agreement:
    """How two estimates ``a`` (the reference) and ``b`` compare in a common gauge.

    ``agree`` is ``max_abs_diff <= tolerance`` with ``tolerance = atol + rtol * scale`` and
    ``scale = max_i |a_i - mean(a)|``, the spread of the reference.
    """

    max_abs_diff: float
    gauge_offset: float
    predicted_offset: float | None
    tolerance: float
    agree: bool
    cost_gap: float
    residual_a: float
    residual_b: float
    explanation: str

    @property
    def offset_removed(self) -> bool:
        """Whether the estimates differed by more than the tolerance before gauge removal."""
        return _offset_matters(self.gauge_offset, self.tolerance)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def agreement(
    problem: Problem,
    a: Solution | np.ndarray,
    b: Solution | np.ndarray,
    *,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
) -> Agreement:
    """Compare ``b`` with the reference ``a`` in a common gauge.

    Parameters
    ----------
    problem
        The problem both estimates solve.
    a, b
        Solutions or state vectors in node order.
    rtol, atol
        Tolerance on the largest difference after mean removal (see :class:`Agreement`).

    Returns
    -------
    Agreement
        ``gauge_offset = mean(a) - mean(b)`` is the constant removed; ``cost_gap`` is
        ``phi(b) - phi(a)`` (gauge invariant).
    """
    xa = problem.check_vector(_vector(a), "a")
    xb = problem.check_vector(_vector(b), "b")
    if problem.coupled:
        return _coupled(problem, a, b, xa, xb, rtol, atol)
    if problem.dim > 1:  # coordinate by coordinate; agree when every coordinate does
        parts = [
            agreement(problem.coordinate(k), xa[:, k], xb[:, k], rtol=rtol, atol=atol)
            for k in range(problem.dim)
        ]
        worst = max(parts, key=lambda p: p.max_abs_diff - p.tolerance)
        return Agreement(
            max_abs_diff=max(p.max_abs_diff for p in parts),
            gauge_offset=worst.gauge_offset,
            predicted_offset=worst.predicted_offset,
            tolerance=min(p.tolerance for p in parts),
            agree=all(p.agree for p in parts),
            cost_gap=sum(p.cost_gap for p in parts),
            residual_a=max(p.residual_a for p in parts),
            residual_b=max(p.residual_b for p in parts),
            explanation="; ".join(f"coordinate {k}: {p.explanation}" for k, p in enumerate(parts)),
        )
    # anchored problems have no gauge: the estimates are compared as they are
    offset = 0.0 if problem.anchored else float(xa.mean() - xb.mean())
    centered_a = xa - xa.mean()
    diff = float(np.max(np.abs(xa - xb - offset)))
    scale = float(np.max(np.abs(centered_a)))
    tolerance = atol + rtol * scale
    gauges = (_gauge(a), _gauge(b))
    predicted = None
    if "degree-weighted" in gauges and gauges[0] != gauges[1]:
        d = problem.distributed.degrees
        predicted = float(d @ xa - d @ xb) / float(d.sum())
    return _verdict(problem, xa, xb, diff, offset, predicted, tolerance, gauges)


def _coupled(
    problem: Problem,
    a: Solution | np.ndarray,
    b: Solution | np.ndarray,
    xa: np.ndarray,
    xb: np.ndarray,
    rtol: float,
    atol: float,
) -> Agreement:
    """A coupled problem's estimates (``(n, d)``, one block system): compared whole, in the
    norm of its error bound (``core.certify``): each coordinate's mean removed (the gauge is
    the translations; nothing on an anchored problem), the largest entry's difference
    against ``atol + rtol`` times the largest entry of the centred reference. The offset
    reported is the coordinate's of largest size."""
    offsets = np.zeros(problem.dim) if problem.anchored else xa.mean(axis=0) - xb.mean(axis=0)
    diff = float(np.max(np.abs(xa - xb - offsets)))
    scale = float(np.max(np.abs(xa - xa.mean(axis=0))))
    tolerance = atol + rtol * scale
    offset = float(offsets[int(np.argmax(np.abs(offsets)))])
    gauges = (_gauge(a), _gauge(b))
    predicted = None
    if "degree-weighted" in gauges and gauges[0] != gauges[1]:  # block degrees D_i
        D = problem.distributed.block_degrees  # sum_i D_i x_i is what Sigma_eta keeps
        weighted = np.einsum("iab,ib->a", D, xa - xb)
        predicted_all = np.linalg.solve(D.sum(axis=0), weighted)
        predicted = float(predicted_all[int(np.argmax(np.abs(offsets)))])
    return _verdict(problem, xa, xb, diff, offset, predicted, tolerance, gauges)


def _verdict(
    problem: Problem,
    xa: np.ndarray,
    xb: np.ndarray,
    diff: float,
    offset: float,
    predicted: float | None,
    tolerance: float,
    gauges: tuple[str, str],
) -> Agreement:
    """The Agreement of two estimates whose difference, gauge offset and tolerance are
    measured (scalar or coupled alike): the costs and residuals of both, the explanation."""
    return Agreement(
        max_abs_diff=diff,
        gauge_offset=offset,
        predicted_offset=predicted,
        tolerance=tolerance,
        agree=diff <= tolerance,
        cost_gap=problem.cost(xb) - problem.cost(xa),
        residual_a=problem.relative_residual(xa),
        residual_b=problem.relative_residual(xb),
        explanation=_explain(offset, predicted, tolerance, gauges),
    )


def _vector(value: Solution | np.ndarray) -> Any:
    return value.x if isinstance(value, Solution) else value


def _gauge(value: Solution | np.ndarray) -> str:
    return value.gauge if isinstance(value, Solution) else "unknown"


def _offset_matters(offset: float, tolerance: float) -> bool:
    return abs(offset) > tolerance


def _explain(
    offset: float, predicted: float | None, tolerance: float, gauges: tuple[str, str]
) -> str:
    if not _offset_matters(offset, tolerance):
        return "same gauge: no constant offset"
    if predicted is not None:
        distributed = "b" if gauges[1] == "degree-weighted" else "a"
        return (
            f"offset {offset:.3g} removed: {distributed} comes from a distributed scheme, "
            "which keeps the degree-weighted mean d^T x / 1^T d of its start, so its limit is "
            f"the optimum shifted by a constant (predicted {predicted:.3g}; 0 on regular "
            "graphs)"
        )
    return (
        f"offset {offset:.3g} removed: least squares fixes x only up to a constant, and the "
        f"two estimates use different gauges ({gauges[0]} vs {gauges[1]})"
    )
