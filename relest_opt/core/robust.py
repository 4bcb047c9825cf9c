"""Robust losses of the whitened residuals, beside the least-squares cost (issue 14).

A measurement's whitened residual is ``r_k = sqrt(w_k) (x_dst - x_src - y_k)``; least squares
minimises ``phi(x) = sum_k r_k^2 / 2`` (eq. 1, :meth:`Problem.cost`), a robust estimator
``sum_k rho(r_k)`` with a loss that grows more slowly for large ``|r|``. With scale ``c``:

========  =================================================  ===========================
loss      ``rho(r)``                                         weight ``psi(r) / r``
========  =================================================  ===========================
l2        ``r^2 / 2``                                        1
huber     ``r^2 / 2`` if ``|r| <= c``, else ``c |r| - c^2/2``  ``min(1, c / |r|)``
cauchy    ``c^2 / 2 log(1 + (r / c)^2)``                     ``1 / (1 + (r / c)^2)``
tukey     ``c^2 / 6 (1 - (1 - (r/c)^2)^3)``, ``|r| <= c``;    ``(1 - (r / c)^2)^2``, 0
          ``c^2 / 6`` beyond                                 beyond
tls       ``min(r^2, c^2) / 2`` (truncated least squares)    1 if ``|r| <= c``, else 0
========  =================================================  ===========================

(GTSAM's ``noiseModel.mEstimator`` and Ceres's loss functions use these forms; Huber and
Cauchy are convex resp. quasi-convex in ``r``, Tukey and TLS are not convex: a solver
minimising them reaches a local optimum.) The default scale is
:func:`robust_scale`: ``1.4826 MAD`` of the residuals, a consistent estimate of the noise
standard deviation under Gaussian noise that a minority of gross errors does not move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relest_opt.core.errors import InvalidProblem

LOSSES = ("l2", "huber", "cauchy", "tukey", "tls")
MAD_TO_SIGMA = 1.482602218505602  # 1 / Phi^-1(3/4)


@dataclass(frozen=True)
class Loss:
    """A robust loss and its scale ``c`` (module text)."""

    name: str
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in LOSSES:
            raise InvalidProblem(f"loss must be one of {', '.join(LOSSES)}, got {self.name!r}")
        scale = self.scale
        if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating)):
            raise InvalidProblem(f"the loss scale must be a number > 0, got {scale!r}")
        if not np.isfinite(scale) or scale <= 0:
            raise InvalidProblem(f"the loss scale must be a finite number > 0, got {scale!r}")

    def rho(self, r: np.ndarray) -> np.ndarray:
        r, c = np.asarray(r, dtype=float), float(self.scale)
        a = np.abs(r)
        if self.name == "l2":
            return 0.5 * r**2
        if self.name == "huber":
            return np.where(a <= c, 0.5 * r**2, c * a - 0.5 * c**2)
        if self.name == "cauchy":
            return 0.5 * c**2 * np.log1p((r / c) ** 2)
        if self.name == "tukey":
            inside = c**2 / 6.0 * (1.0 - (1.0 - np.minimum(a / c, 1.0) ** 2) ** 3)
            return np.where(a <= c, inside, c**2 / 6.0)
        return 0.5 * np.minimum(r**2, c**2)  # tls

    def weight(self, r: np.ndarray) -> np.ndarray:
        """``psi(r) / r``: the weight of a measurement in an iteratively reweighted step."""
        r, c = np.asarray(r, dtype=float), float(self.scale)
        a = np.abs(r)
        if self.name == "l2":
            return np.ones_like(r)
        if self.name == "huber":
            with np.errstate(divide="ignore"):
                return np.where(a <= c, 1.0, c / np.where(a > 0, a, 1.0))
        if self.name == "cauchy":
            return 1.0 / (1.0 + (r / c) ** 2)
        if self.name == "tukey":
            return np.where(a <= c, (1.0 - (a / c) ** 2) ** 2, 0.0)
        return np.where(a <= c, 1.0, 0.0)  # tls

    def psi(self, r: np.ndarray) -> np.ndarray:
        """``rho'(r)``."""
        return self.weight(r) * np.asarray(r, dtype=float)


def robust_scale(residuals: np.ndarray) -> float:
    """``1.4826 median(|r - median(r)|)``; the residuals' spread when the MAD is 0."""
    r = np.asarray(residuals, dtype=float).ravel()
    if r.size == 0 or not np.all(np.isfinite(r)):
        raise InvalidProblem("robust_scale needs finite residuals")
    mad = float(np.median(np.abs(r - np.median(r))))
    if mad > 0:
        return MAD_TO_SIGMA * mad
    spread = float(np.max(np.abs(r - np.median(r))))
    return spread if spread > 0 else 1.0
