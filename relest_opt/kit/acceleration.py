"""Optimal parameters and predicted rates of the accelerated distributed schemes.

All schemes iterate on the same local exchange as Sigma_eta, whose error operator is
``I - alpha D^-1 L`` up to the scheme's memory. ``D^-1 L`` is similar to the normalized
Laplacian, so its nonzero eigenvalues lie in ``[l_1, l_{n-1}]`` and everything below follows
from those two numbers (a :class:`~relest_opt.core.spectral.SpectralSummary`) with
``kappa = l_{n-1} / l_1``:

- over-relaxation (Sigma_eta with eta allowed below 0): ``eta = 1 - 2 / (l_1 + l_{n-1})``,
  rate ``(kappa - 1) / (kappa + 1)``: eq. (22)-(23) without the restriction ``eta >= 0``
  (Young's optimal relaxation of the Jacobi iteration);
- heavy ball (Polyak), two registers per agent: ``alpha = 4 / (sqrt l_1 + sqrt l_{n-1})^2``,
  ``beta = ((sqrt kappa - 1) / (sqrt kappa + 1))^2``, rate ``sqrt(beta)``;
- Chebyshev semi-iteration with bounds ``[a, b]`` containing ``[l_1, l_{n-1}]``: rate
  ``(sqrt(b/a) - 1) / (sqrt(b/a) + 1)`` (asymptotic; exact bounds give heavy ball's rate).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from relest_opt.core.spectral import SpectralBounds, SpectralSummary


@dataclass(frozen=True)
class AcceleratedParameters:
    """The optimal parameters of each accelerated scheme for one spectrum."""

    lambda_1: float
    lambda_max: float
    kappa: float
    over_relaxation_eta: float
    rate_over_relaxation: float
    heavy_ball_alpha: float
    heavy_ball_beta: float
    rate_heavy_ball: float
    chebyshev_bounds: tuple[float, float]
    rate_chebyshev: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def accelerated_parameters(summary: SpectralSummary | SpectralBounds) -> AcceleratedParameters:
    """Optimal parameters and rates from ``l_1`` and ``l_{n-1}`` (module docstring), or from
    bounds on them (:func:`relest_opt.spectral_bounds`): then optimal for the wider interval."""
    low, high = summary.lambda_1, summary.lambda_max
    kappa = high / low
    root = math.sqrt(kappa)
    return AcceleratedParameters(
        lambda_1=low,
        lambda_max=high,
        kappa=kappa,
        over_relaxation_eta=1.0 - 2.0 / (low + high),
        rate_over_relaxation=(kappa - 1.0) / (kappa + 1.0),
        heavy_ball_alpha=4.0 / (math.sqrt(low) + math.sqrt(high)) ** 2,
        heavy_ball_beta=((root - 1.0) / (root + 1.0)) ** 2,
        rate_heavy_ball=(root - 1.0) / (root + 1.0),
        chebyshev_bounds=(low, high),
        rate_chebyshev=chebyshev_rate(low, high),
    )


def chebyshev_rate(lower: float, upper: float) -> float:
    """Asymptotic rate of Chebyshev semi-iteration for a spectrum bounded by ``[lower, upper]``."""
    root = math.sqrt(upper / lower)
    return (root - 1.0) / (root + 1.0)


def relaxation_rate(eta: float, lambda_1: float, lambda_max: float) -> float:
    """Rate of ``x <- eta x + (1 - eta)(F0 x + u0)`` for any eta: ``max |1 - (1 - eta) l|``."""
    step = 1.0 - eta
    return max(abs(1.0 - step * lambda_1), abs(1.0 - step * lambda_max))


def heavy_ball_rate(alpha: float, beta: float, lambda_1: float, lambda_max: float) -> float:
    """Spectral radius of heavy ball's two-register iteration over ``l in {l_1, l_{n-1}}``.

    Per eigenvalue ``l`` the error obeys ``e+ = (1 + beta - alpha l) e - beta e-``, whose
    characteristic roots are ``z^2 - (1 + beta - alpha l) z + beta = 0``; the extreme
    eigenvalues decide, since ``|z|`` is ``sqrt(beta)`` in between (complex roots) and grows
    toward the ends.
    """
    worst = 0.0
    for lam in (lambda_1, lambda_max):
        b = 1.0 + beta - alpha * lam
        disc = b * b - 4.0 * beta
        if disc < 0:
            worst = max(worst, math.sqrt(beta))
        else:
            worst = max(worst, (abs(b) + math.sqrt(disc)) / 2.0)
    return worst
