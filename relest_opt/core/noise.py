"""Noise models for simulated relative measurements.

A measurement of ``x_j - x_i`` is the true difference plus an independent draw of the noise
model. The paper corrupts measurements with additive uniform noise (Sec. V); that is the
default here, :class:`Uniform` with amplitude 0.1, i.e. noise drawn from U(-0.1, 0.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from relest_opt.core.errors import InvalidProblem

DEFAULT_AMPLITUDE = 0.1


class NoiseModel(Protocol):
    """Anything that draws ``size`` independent noise samples from a numpy Generator."""

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray: ...


@dataclass(frozen=True)
class Uniform:
    """Additive noise drawn from U(-amplitude, amplitude) (the paper's set-up)."""

    amplitude: float = DEFAULT_AMPLITUDE

    def __post_init__(self) -> None:
        _check_scale("uniform amplitude", self.amplitude)

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        return rng.uniform(-self.amplitude, self.amplitude, size)

    @property
    def variance(self) -> float:
        return self.amplitude**2 / 3.0


@dataclass(frozen=True)
class Gaussian:
    """Additive noise drawn from N(0, sigma^2)."""

    sigma: float = DEFAULT_AMPLITUDE

    def __post_init__(self) -> None:
        _check_scale("gaussian sigma", self.sigma)

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        return rng.normal(0.0, self.sigma, size)

    @property
    def variance(self) -> float:
        return self.sigma**2


@dataclass(frozen=True)
class Noiseless:
    """No noise: measurements equal the true differences."""

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        return np.zeros(size)

    @property
    def variance(self) -> float:
        return 0.0


_FAMILIES = {"uniform": Uniform, "gaussian": Gaussian}


def parse_noise(spec: str | NoiseModel) -> NoiseModel:
    """A noise model from ``"uniform"``, ``"uniform:0.2"``, ``"gaussian:0.05"``, ``"none"``.

    A NoiseModel instance is returned unchanged.
    """
    if not isinstance(spec, str):
        if not callable(getattr(spec, "sample", None)):
            raise InvalidProblem(
                f"noise must be a spec string or a model with a sample(rng, size) method, "
                f"got {type(spec).__name__}"
            )
        return spec
    name, _, value = spec.strip().lower().partition(":")
    if name == "none":
        return Noiseless()
    if name not in _FAMILIES:
        raise InvalidProblem(
            f"unknown noise model {spec!r}; use one of 'uniform[:amplitude]', "
            "'gaussian[:sigma]', 'none'"
        )
    if not value:
        return _FAMILIES[name]()
    try:
        scale = float(value)
    except ValueError:
        raise InvalidProblem(
            f"noise spec {spec!r}: {value!r} is not a number; write e.g. '{name}:0.1'"
        ) from None
    return _FAMILIES[name](scale)


MAX_SCALE = 1e150  # beyond it the measurements' squares overflow (see Problem's checks)


def _check_scale(what: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value <= MAX_SCALE):
        raise InvalidProblem(f"{what} must be a finite number in [0, {MAX_SCALE:g}], got {value!r}")
