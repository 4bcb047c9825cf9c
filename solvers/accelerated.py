"""Accelerated synchronous schemes: ``over-relaxation``, ``heavy-ball``, ``chebyshev``.

Each step is the exchange of Sigma_eta (one value per neighbour, one local mat-vec row) and a
local update, in the loop of :class:`relest_opt.kit.ConsensusScheme`. With
``g = F0 x + u0 - x`` (agent ``i`` computes ``g_i`` from its neighbours' values and its own
measurements) and ``kappa = l_{n-1} / l_1`` of the normalized Laplacian:

- ``over-relaxation``: ``x+ = x + (1 - eta) g``, Sigma_eta with ``eta < 0`` allowed;
  optimal ``eta = 1 - 2 / (l_1 + l_{n-1})``, rate ``(kappa - 1) / (kappa + 1)``. Stable for
  ``1 - 2 / l_{n-1} < eta < 1``. Global scalar: ``eta``.
- ``heavy-ball``: ``x+ = x + alpha g + beta (x - x-)``, two registers per agent (the current
  and previous value); optimal ``alpha, beta`` give rate ``(sqrt kappa - 1)/(sqrt kappa + 1)``.
  Stable for ``0 <= beta < 1`` and ``0 < alpha < 2 (1 + beta) / l_{n-1}``. Global scalars:
  ``alpha``, ``beta``.
- ``chebyshev``: Chebyshev semi-iteration, ``x+ = omega_t (x + gamma g) + (1 - omega_t) x-``
  with ``gamma = 2 / (a + b)`` and ``omega_t`` from the three-term Chebyshev recurrence, for
  bounds ``[a, b]`` on ``[l_1, l_{n-1}]``. Global scalars: ``a``, ``b`` and the step count
  ``t`` (a common clock). Rate ``(sqrt(b/a) - 1)/(sqrt(b/a) + 1)``: loose bounds (``a`` below
  ``l_1`` or ``b`` above ``l_{n-1}``) still converge, at the rate of the wider interval;
  bounds that exclude part of the spectrum are refused, since eigenvalues above ``a + b``
  make the iteration diverge.

Parameters default to ``"optimal"`` (from :func:`relest_opt.kit.accelerated_parameters`
on the problem's spectrum). With ``spectrum="estimate"`` (the default) that spectrum is
:func:`relest_opt.spectral_bounds`: a lower bound on ``l_1`` and an upper one on ``l_{n-1}``
from a short Lanczos run, whose cost is a fraction of the iteration's (a 10^5-node random
4-regular graph: 0.05 s against 22 s for the exact values); the iterations it costs over the
exact-bound design, from the wider interval, are measured in the tests (within 10%).
``spectrum="exact"`` designs from :func:`relest_opt.spectral_summary` (the paper's values).
User-given parameters are checked against the exact spectrum before the run.
All three keep ``d^T x`` at its start, so their limit from ``x0 = 0`` is Sigma_eta's: the
degree-weighted gauge.

Coupled vector states (``d x d`` informations): the exchange is Sigma_eta's with blocks
(``solvers/distributed.py``) and the ``l_i`` are the block normalized Laplacian's, off its
``d`` null vectors; ``spectral_summary`` and ``spectral_bounds`` give them on a coupled
problem, so the designs and the rates above hold unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt import InvalidOption, Problem, options, spectral_bounds, spectral_summary
from relest_opt.core.spectral import SpectralBounds, SpectralSummary
from relest_opt.kit import (
    AUTO_STEPS_FLOOR,
    CONSENSUS_OPTIONS,
    ConsensusScheme,
    Plan,
    accelerated_parameters,
    chebyshev_rate,
    heavy_ball_rate,
    relaxation_rate,
)


def _optimal(help: str) -> options.Number:
    """A parameter that defaults to its optimal value from the spectrum."""
    return options.Number("optimal", help, words=("optimal",))


SPECTRUM_OPTION = options.Choice(
    "estimate",
    "where 'optimal' parameters come from: 'estimate', Lanczos bounds in a few mat-vecs "
    "(ro.spectral_bounds); 'exact', l_1 and l_max to 1e-12 (ro.spectral_summary)",
    choices=("estimate", "exact"),
)


def _spectrum(problem: Problem, options: Mapping[str, Any]) -> SpectralSummary | SpectralBounds:
    """The spectrum the 'optimal' parameters are designed from: both have ``lambda_1`` (a
    lower bound when estimated) and ``lambda_max`` (an upper bound when estimated)."""
    if options["spectrum"] == "exact":
        return spectral_summary(problem)
    # never more mat-vecs than the run it designs may take (a ribbon's l_1 would need 13 630);
    # with max_iter="auto" the run's budget follows from these bounds, so Lanczos gets the floor
    budget = options["max_iter"]
    return spectral_bounds(problem, max_steps=AUTO_STEPS_FLOOR if budget == "auto" else budget)


def _spectrum_info(s: SpectralSummary | SpectralBounds) -> dict[str, Any]:
    return {"spectrum": s.method, "lambda_1": s.lambda_1, "lambda_max": s.lambda_max}


class OverRelaxation(ConsensusScheme):
    name = "over-relaxation"
    summary = "Sigma_eta with eta < 0 allowed: rate (kappa-1)/(kappa+1) on every graph"
    accepts_coupled = True  # d x d blocks, designed from the block spectrum (module text)
    schema: Mapping[str, Any] = {
        **CONSENSUS_OPTIONS,
        "eta": _optimal("relaxation; stable for 1 - 2 / l_max < eta < 1"),
        "spectrum": SPECTRUM_OPTION,
    }

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        eta = options["eta"]
        if eta != "optimal":
            s = spectral_summary(problem)
            if relaxation_rate(eta, s.lambda_1, s.lambda_max) >= 1.0:
                raise InvalidOption(
                    f"over-relaxation: eta={eta:g} is unstable on this graph: the iteration "
                    f"converges only for {1 - 2 / s.lambda_max:.6g} < eta < 1 "
                    f"(l_max = {s.lambda_max:.6g}); use eta='optimal'"
                )
        return options

    def plan(self, problem: Problem, options: Mapping[str, Any], x0: np.ndarray) -> Plan:
        if options["eta"] == "optimal":
            s = _spectrum(problem, options)
            p = accelerated_parameters(s)
            return Plan(
                eta=p.over_relaxation_eta,
                predicted_rate=p.rate_over_relaxation,
                info=_spectrum_info(s),
            )
        s = spectral_summary(problem)
        eta = options["eta"]
        return Plan(eta=eta, predicted_rate=relaxation_rate(eta, s.lambda_1, s.lambda_max))


class HeavyBall(ConsensusScheme):
    name = "heavy-ball"
    summary = "heavy ball, two registers per agent: rate (sqrt(kappa)-1)/(sqrt(kappa)+1)"
    accepts_coupled = True  # d x d blocks, designed from the block spectrum (module text)
    schema: Mapping[str, Any] = {
        **CONSENSUS_OPTIONS,
        "alpha": _optimal("step; stable for 0 < alpha < 2 (1 + beta) / l_max"),
        "beta": _optimal("momentum; stable for 0 <= beta < 1"),
        "spectrum": SPECTRUM_OPTION,
    }

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        alpha, beta = options["alpha"], options["beta"]
        if (alpha == "optimal") != (beta == "optimal"):
            raise InvalidOption("heavy-ball: give both alpha and beta, or neither ('optimal')")
        if alpha != "optimal":
            s = spectral_summary(problem)
            if not (0.0 <= beta < 1.0 and 0.0 < alpha < 2.0 * (1.0 + beta) / s.lambda_max):
                raise InvalidOption(
                    f"heavy-ball: alpha={alpha:g}, beta={beta:g} is unstable on this graph: "
                    f"it needs 0 <= beta < 1 and 0 < alpha < 2 (1 + beta) / l_max = "
                    f"{2 * (1 + beta) / s.lambda_max:.6g}; use the optimal values"
                )
        return options

    def plan(self, problem: Problem, options: Mapping[str, Any], x0: np.ndarray) -> Plan:
        if options["alpha"] == "optimal":
            s = _spectrum(problem, options)
            p = accelerated_parameters(s)
            alpha, beta, predicted = p.heavy_ball_alpha, p.heavy_ball_beta, p.rate_heavy_ball
        else:
            s = spectral_summary(problem)
            alpha, beta = options["alpha"], options["beta"]
            predicted = heavy_ball_rate(alpha, beta, s.lambda_1, s.lambda_max)

        def update(t: int, x: np.ndarray, y: np.ndarray, prev: np.ndarray, out: Any) -> None:
            # y = x + alpha g (the exchange with eta = 1 - alpha); out = y + beta (x - x-)
            np.subtract(x, prev, out=out)
            out *= beta
            out += y

        info = {"alpha": alpha, "beta": beta, **_spectrum_info(s)}
        return Plan(eta=1.0 - alpha, update=update, predicted_rate=predicted, info=info)


class Chebyshev(ConsensusScheme):
    name = "chebyshev"
    summary = "Chebyshev semi-iteration from spectral bounds [a, b]"
    accepts_coupled = True  # d x d blocks, designed from the block spectrum (module text)
    schema: Mapping[str, Any] = {
        **CONSENSUS_OPTIONS,
        "lower": _optimal("lower spectral bound a, at most l_1 ('optimal': l_1)"),
        "upper": _optimal("upper spectral bound b, at least l_max ('optimal': l_max)"),
        "spectrum": SPECTRUM_OPTION,
    }

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        lower, upper = options["lower"], options["upper"]
        if lower != "optimal" or upper != "optimal":
            s = spectral_summary(problem)
            low = s.lambda_1 if lower == "optimal" else lower
            high = s.lambda_max if upper == "optimal" else upper
            if not 0.0 < low <= high:
                raise InvalidOption(
                    f"chebyshev: bounds must satisfy 0 < lower <= upper, got [{low:g}, {high:g}]"
                )
            tiny = 1e-12 * s.lambda_max
            if low > s.lambda_1 + tiny or high < s.lambda_max - tiny:
                raise InvalidOption(
                    f"chebyshev: the bounds [{low:.6g}, {high:.6g}] exclude part of the "
                    f"spectrum [l_1, l_max] = [{s.lambda_1:.6g}, {s.lambda_max:.6g}]; the "
                    "iteration can then diverge. Widen them, or use 'optimal'"
                )
        return options

    def plan(self, problem: Problem, options: Mapping[str, Any], x0: np.ndarray) -> Plan:
        given = options["lower"] != "optimal" and options["upper"] != "optimal"
        s = spectral_summary(problem) if given else _spectrum(problem, options)
        low = s.lambda_1 if options["lower"] == "optimal" else options["lower"]
        high = s.lambda_max if options["upper"] == "optimal" else options["upper"]
        gamma = 2.0 / (low + high)
        mu2 = ((high - low) / (high + low)) ** 2
        omega = [1.0]  # omega_1 = 1: the first step is plain relaxation

        def update(t: int, x: np.ndarray, y: np.ndarray, prev: np.ndarray, out: Any) -> None:
            # y = x + gamma g (exchange with eta = 1 - gamma); out = w y + (1 - w) x-
            if t == 0:
                w = 1.0
            else:
                w = 1.0 / (1.0 - 0.5 * mu2) if t == 1 else 1.0 / (1.0 - 0.25 * mu2 * omega[0])
            omega[0] = w
            np.multiply(y, w, out=out)
            out += (1.0 - w) * prev

        info = {"lower": low, "upper": high, **_spectrum_info(s)}
        return Plan(
            eta=1.0 - gamma, update=update, predicted_rate=chebyshev_rate(low, high), info=info
        )
