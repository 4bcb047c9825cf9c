"""Solver options declared as data: one schema per solver, checked, documented and tested here.

A solver lists every option it accepts in its ``schema``, a mapping from name to an
:class:`Option` that knows its default, what values it accepts, how to say so, and which
values it must refuse::

    class MySolver(ro.Solver):
        schema = {
            "tol": options.Positive(1e-8, "relative residual the run must reach"),
            "max_iter": options.Count(1000, "iterations", low=1),
            "eta": options.Number("optimal", "memory", low=0, high=1, high_open=True,
                                  words=("optimal",)),
        }

The core merges the caller's options with the defaults, refuses unknown names and
out-of-range values (:class:`~relest_opt.core.errors.InvalidOption`, naming what is accepted)
before any work starts, and only then calls the solver's ``validate`` for checks that need
the problem (a parameter against the graph's spectrum). ``relest-opt solvers --options NAME``
prints the schema; the conformance kit feeds every option the values its schema must refuse.

:func:`parse_assignments` reads the command line's one option syntax,
``[SOLVER.]KEY=VALUE``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from relest_opt.core.errors import InvalidOption, InvalidProblem


@dataclass(frozen=True)
class Option:
    """One accepted option: its default, a line of help, and the values it accepts.

    ``words`` are strings accepted as they are (``"optimal"``, ``"auto"``); ``nullable``
    accepts ``None`` (unset: the backend's own default). Subclasses check everything else;
    the base class accepts any value (options of solvers written before the schema).
    """

    default: Any = None
    help: str = ""
    words: tuple[str, ...] = ()
    nullable: bool = False
    hint: str = ""

    def check(self, solver: str, name: str, value: Any, problem: Any = None) -> Any:
        """``value`` normalised, or :class:`InvalidOption` saying what is accepted."""
        if value is None and self.nullable:
            return None
        if isinstance(value, str) and value in self.words:
            return value
        try:
            return self._check(name, value, problem)
        except _Refused as exc:
            detail = f" ({exc})" if str(exc) else ""
            hint = f"; {self.hint}" if self.hint else ""
            raise InvalidOption(
                f"{solver}: {name}={value!r} is not accepted{detail}; {name} must be "
                f"{self.describe()}{hint}"
            ) from None

    def describe(self) -> str:
        """What is accepted, in words: ``"'optimal' or a number in [0, 1)"``."""
        parts = [repr(word) for word in self.words] + [self._describe()]
        if self.nullable:
            parts.append("None")
        return " or ".join(part for part in parts if part)

    def refused(self) -> list[Any]:
        """Values the option must refuse: the conformance kit passes each and expects an
        InvalidOption."""
        return []

    def _check(self, name: str, value: Any, problem: Any) -> Any:
        return value

    def _describe(self) -> str:
        return "any value"


class _Refused(Exception):
    pass


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Number(Option):
    """A finite real number, optionally within ``[low, high]`` (ends open when asked)."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def _check(self, name: str, value: Any, problem: Any) -> float:
        if not _is_real(value) or not math.isfinite(value):
            raise _Refused("not a finite number")
        value = float(value)
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            raise _Refused("out of range")
        if self.high is not None and (value > self.high or (self.high_open and value == self.high)):
            raise _Refused("out of range")
        return value

    def _describe(self) -> str:
        if self.low is None and self.high is None:
            return "a finite number"
        if self.high is None:
            return f"a number {'>' if self.low_open else '>='} {self.low:g}"
        if self.low is None:
            return f"a number {'<' if self.high_open else '<='} {self.high:g}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"a number in {left}{self.low:g}, {self.high:g}{right}"

    def refused(self) -> list[Any]:
        bad: list[Any] = [float("nan"), "not-a-number"]
        if self.low is not None:
            bad.append(self.low - 1.0 if not self.low_open else self.low)
        if self.high is not None:
            bad.append(self.high + 1.0 if not self.high_open else self.high)
        return bad


@dataclass(frozen=True)
class Positive(Number):
    """A finite number ``> 0`` (tolerances, limits)."""

    low: float | None = 0.0
    low_open: bool = True

    def _describe(self) -> str:
        return "a finite number > 0"

    def refused(self) -> list[Any]:
        return [-1.0, 0.0, float("nan"), float("inf"), "not-a-number"]


@dataclass(frozen=True)
class Count(Option):
    """An integer ``>= low`` (booleans refused)."""

    low: int = 0

    def _check(self, name: str, value: Any, problem: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise _Refused("not an integer")
        if value < self.low:
            raise _Refused("out of range")
        return int(value)

    def _describe(self) -> str:
        return f"an integer >= {self.low}"

    def refused(self) -> list[Any]:
        return [self.low - 1, 2.5, True]


@dataclass(frozen=True)
class Flag(Option):
    """``True`` or ``False``."""

    def _check(self, name: str, value: Any, problem: Any) -> bool:
        if not isinstance(value, (bool, np.bool_)):
            raise _Refused("")
        return bool(value)

    def _describe(self) -> str:
        return "True or False"

    def refused(self) -> list[Any]:
        return ["yes", 2]


@dataclass(frozen=True)
class Choice(Option):
    """One of a fixed set of strings."""

    choices: tuple[str, ...] = ()

    def _check(self, name: str, value: Any, problem: Any) -> str:
        if value not in self.choices:
            raise _Refused("")
        return str(value)

    def _describe(self) -> str:
        return "one of " + ", ".join(repr(c) for c in self.choices)

    def refused(self) -> list[Any]:
        return ["no-such-choice", 3]


@dataclass(frozen=True)
class Backend(Option):
    """A dict of settings passed through to a backend unchanged (None means empty)."""

    nullable: bool = False

    def check(self, solver: str, name: str, value: Any, problem: Any = None) -> dict[str, Any]:
        if value is None:
            return {}
        return super().check(solver, name, value, problem)

    def _check(self, name: str, value: Any, problem: Any) -> dict[str, Any]:
        if not isinstance(value, Mapping):
            raise _Refused("")
        return dict(value)

    def _describe(self) -> str:
        return "a dict of backend settings"

    def refused(self) -> list[Any]:
        return [3, "eps=1"]


@dataclass(frozen=True)
class Vector(Option):
    """One finite number per node, in the order of ``problem.nodes`` (None: the default)."""

    nullable: bool = True

    def check(self, solver: str, name: str, value: Any, problem: Any = None) -> Any:
        if value is None or problem is None:  # no problem yet: its length is checked later
            return value
        try:
            return problem.check_vector(value, name)
        except InvalidProblem as exc:
            raise InvalidOption(f"{solver}: {exc}") from None

    def _describe(self) -> str:
        return "a vector of one finite number per node"

    def refused(self) -> list[Any]:
        return [np.zeros(3), "zeros"]


@dataclass(frozen=True)
class IntegerList(Option):
    """A non-empty list of integers >= ``low``."""

    low: int = 0

    def _check(self, name: str, value: Any, problem: Any) -> list[int]:
        if not isinstance(value, (list, tuple)) or not value:
            raise _Refused("not a non-empty list")
        if not all(isinstance(k, int) and not isinstance(k, bool) and k >= self.low for k in value):
            raise _Refused(f"not all integers >= {self.low}")
        return [int(k) for k in value]

    def _describe(self) -> str:
        return f"a non-empty list of integers >= {self.low}"

    def refused(self) -> list[Any]:
        return [[], [self.low - 1], 5]


@dataclass(frozen=True)
class Pair(Option):
    """Two finite numbers (a position on a map)."""

    def _check(self, name: str, value: Any, problem: Any) -> list[float]:
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise _Refused("not a pair")
        if not all(_is_real(v) and math.isfinite(v) for v in value):
            raise _Refused("not finite numbers")
        return [float(v) for v in value]

    def _describe(self) -> str:
        return "a pair of finite numbers"

    def refused(self) -> list[Any]:
        return [[1.0], "here", [1.0, float("nan")]]


@dataclass(frozen=True)
class Text(Option):
    """A non-empty string."""

    def _check(self, name: str, value: Any, problem: Any) -> str:
        if not isinstance(value, str) or not value.strip():
            raise _Refused()
        return value

    def _describe(self) -> str:
        return "a non-empty string"

    def refused(self) -> list[Any]:
        return ["", 3]


@dataclass(frozen=True)
class Table(Option):
    """A table of names to numbers, strings or booleans (another solver's options)."""

    def _check(self, name: str, value: Any, problem: Any) -> dict[str, Any]:
        if not isinstance(value, Mapping) or not all(
            isinstance(k, str) and isinstance(v, (int, float, str, bool)) for k, v in value.items()
        ):
            raise _Refused()
        return dict(value)

    def _describe(self) -> str:
        return "a table of names to numbers, strings or booleans"

    def refused(self) -> list[Any]:
        return [[1], {"a": [1]}]


@dataclass(frozen=True)
class Schema:
    """The options of one solver: merged, checked and described in one place."""

    solver: str
    options: Mapping[str, Option] = field(default_factory=dict)

    @property
    def defaults(self) -> dict[str, Any]:
        return {name: option.default for name, option in self.options.items()}

    def merge(self, given: Mapping[str, Any], problem: Any = None) -> dict[str, Any]:
        """The defaults updated by ``given``, every value checked (unknown names refused)."""
        unknown = sorted(set(given) - set(self.options))
        if unknown:
            accepted = ", ".join(sorted(self.options)) or "none"
            raise InvalidOption(
                f"solver {self.solver!r} does not accept option(s) {', '.join(unknown)}; "
                f"accepted options: {accepted}"
            )
        merged = {**self.defaults, **given}
        return {
            name: self.options[name].check(self.solver, name, value, problem)
            for name, value in merged.items()
        }

    def rows(self) -> list[list[str]]:
        """``[name, default, accepted values, help]`` per option, for ``relest-opt solvers``."""
        return [
            [name, repr(option.default), option.describe(), option.help]
            for name, option in self.options.items()
        ]


# ---------------------------------------------------------------------- the command line
def parse_assignments(entries: Sequence[str]) -> dict[str | None, dict[str, Any]]:
    """The command line's one option syntax: ``[SOLVER.]KEY=VALUE``, repeatable.

    ``["eta=0.2", "osqp.eps_abs=1e-9"]`` -> ``{None: {"eta": 0.2}, "osqp": {"eps_abs":
    1e-9}}``: keys without a solver go to every solver of the command that accepts them.
    Values become int, float, bool or None where they read as one, else stay strings.

    >>> parse_assignments(["max_iter=500", "sigma-eta.eta=optimal"])
    {None: {'max_iter': 500}, 'sigma-eta': {'eta': 'optimal'}}
    """
    parsed: dict[str | None, dict[str, Any]] = {}
    for entry in entries:
        key, sep, raw = entry.partition("=")
        solver, dot, name = key.strip().rpartition(".")
        if not sep or not name.strip() or (dot and not solver.strip()):
            raise InvalidProblem(
                f"options are written [SOLVER.]KEY=VALUE (e.g. max_iter=500 or "
                f"osqp.eps_abs=1e-9), got {entry!r}"
            )
        parsed.setdefault(solver.strip() or None, {})[name.strip()] = _value(raw.strip())
    return parsed


def options_for(
    assignments: Mapping[str | None, Mapping[str, Any]], solver: str, accepted: Sequence[str]
) -> dict[str, Any]:
    """The options of :func:`parse_assignments` that apply to ``solver``: its own, and the
    unprefixed ones it accepts."""
    shared = {k: v for k, v in assignments.get(None, {}).items() if k in accepted}
    return {**shared, **assignments.get(solver, {})}


def _value(raw: str) -> Any:
    lowered = raw.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered == "none":
        return None
    for kind in (int, float):
        try:
            return kind(raw)
        except ValueError:
            continue
    return raw


# ---------------------------------------------------------------------- one-call checks
def count(solver: str, name: str, value: Any, low: int = 0) -> int:
    """An integer option ``>= low``: :class:`Count` as one call, for ``validate`` methods."""
    return Count(low=low).check(solver, name, value)


def positive(solver: str, name: str, value: Any) -> float:
    """A finite number ``> 0``: :class:`Positive` as one call, for ``validate`` methods."""
    return Positive().check(solver, name, value)


def flag(solver: str, name: str, value: Any) -> bool:
    """``True`` or ``False``: :class:`Flag` as one call."""
    return Flag().check(solver, name, value)


def mapping(solver: str, name: str, value: Any) -> dict[str, Any]:
    """A dict of backend settings (None: empty): :class:`Backend` as one call."""
    return Backend().check(solver, name, value)
