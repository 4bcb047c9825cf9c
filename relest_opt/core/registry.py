"""The registry of solvers: entry points of the group ``relest_opt.solvers``, loaded lazily.

The built-in solvers register exactly as a third-party plug-in does::

    [project.entry-points."relest_opt.solvers"]
    my-solver = "my_package.module:MySolver"

Asking for one solver (:func:`get_solver`, :func:`solver_info`) loads that entry point and
checks that its backend imports, nothing else: solving with ``pinv`` never imports cvxpy.
Only listing every solver (:func:`registry`, :func:`available_solvers`, ``relest-opt
solvers``) loads them all; so does asking which solvers declare a capability
(:func:`declaring`: the solvers that accept anchors, for the core's refusal; the reference
solver, for the conformance kit), which the core does only where the cost does not matter.
The core names no solver: it knows them by what their classes declare.
"""

from __future__ import annotations

import difflib
import functools
import importlib.metadata as metadata
from collections.abc import Sequence
from dataclasses import dataclass

from relest_opt.core.errors import InvalidProblem, SolverUnavailable, UnknownSolver
from relest_opt.core.interface import Solver
from relest_opt.core.robust import is_robust

ENTRY_POINT_GROUP = "relest_opt.solvers"


@dataclass(frozen=True)
class SolverInfo:
    """One registered name: its class if it loads and can run here, otherwise why not."""

    name: str
    solver: type[Solver] | None
    reason: str | None
    source: str

    @property
    def available(self) -> bool:
        return self.reason is None


def unknown_solver_message(name: object, known: Sequence[str]) -> str:
    """What an unknown solver name is told: the nearest registered names, if any are close,
    and where the whole list is."""
    close = difflib.get_close_matches(str(name), list(known), n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return f"unknown solver {name!r}{hint} (`relest-opt solvers` lists all {len(known)})"


@functools.cache
def _entry_points() -> dict[str, metadata.EntryPoint]:
    """Every registered name and its entry point, none loaded (the first claim of a name
    keeps it)."""
    found: dict[str, metadata.EntryPoint] = {}
    for point in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        found.setdefault(point.name, point)
    return found


def registered_names() -> list[str]:
    """Every registered solver name, sorted, without loading any solver."""
    return list(_entry_points())


@functools.cache
def solver_info(name: str) -> SolverInfo:
    """Load one entry point and say whether its solver can run here.

    Raises
    ------
    UnknownSolver
        When no solver has that name (the message lists the valid names).
    """
    points = _entry_points()
    if name not in points:
        if not points:
            raise UnknownSolver(
                f"unknown solver {name!r}: no solvers are registered at all; install the "
                "package (pip install -e .) so its entry points exist"
            )
        raise UnknownSolver(unknown_solver_message(name, list(points)))
    point = points[name]
    try:
        cls = point.load()
    except Exception as exc:
        reason = f"entry point failed to load ({type(exc).__name__}: {exc})"
        return SolverInfo(name, None, reason, point.value)
    if not (isinstance(cls, type) and issubclass(cls, Solver)):
        return SolverInfo(
            name, cls, f"{point.value} is not a relest_opt.Solver subclass", point.value
        )
    if getattr(cls, "name", None) != name:
        reason = f"entry point {name!r} loads a solver named {cls.name!r}"
        return SolverInfo(name, cls, reason, point.value)
    return SolverInfo(name, cls, cls.unavailable_reason(), point.value)


def registry() -> dict[str, SolverInfo]:
    """Every registered solver, each loaded and checked (slow: imports every backend)."""
    return {name: solver_info(name) for name in _entry_points()}


def refresh_registry() -> None:
    """Forget what was found (after installing a plug-in in a running process)."""
    _entry_points.cache_clear()
    solver_info.cache_clear()
    declaring.cache_clear()


def available_solvers() -> list[str]:
    """Names of the registered solvers that can run on this machine (loads them all)."""
    return [name for name, info in registry().items() if info.available]


def least_squares_solvers() -> list[str]:
    """The registered solvers whose default options estimate by least squares: all but the
    robust ones (a robust ``loss`` by default, ``core.robust.is_robust``), which estimate
    something else. An unloadable solver is listed (its row says why)."""
    names = []
    for name in registered_names():
        solver = solver_info(name).solver
        if solver is None or not is_robust(solver, solver.defaults):
            names.append(name)
    return names


@functools.cache
def declaring(capability: str) -> tuple[str, ...]:
    """The registered solvers that can run here and whose class declares ``capability`` (a
    boolean class attribute of :class:`Solver`: ``accepts_anchors``, ``reference``) true,
    sorted. Loads every entry point, and the backends of the solvers that declare it: for an
    error message or a choice made once, not a hot path."""
    if not isinstance(getattr(Solver, capability, None), bool):
        raise ValueError(f"{capability!r} is not a capability a relest_opt.Solver declares")
    names = []
    for name, point in _entry_points().items():
        try:
            cls = point.load()
        except Exception:  # an unloadable entry point declares nothing (registry() says why)
            continue
        if getattr(cls, capability, False) is True and is_available(name):
            names.append(name)
    return tuple(names)


def reference_solver() -> str:
    """The name of the solver others are checked against (the conformance kit's reference):
    the first registered solver that can run here and declares ``reference`` (the built-in
    ``sparse-direct`` does).

    Raises
    ------
    SolverUnavailable
        When none does.
    """
    found = declaring("reference")
    if not found:
        raise SolverUnavailable(
            "no registered solver declares reference = True and can run here: the built-in "
            "solvers' entry points may be missing (pip install -e .)"
        )
    return found[0]


def is_available(name: str) -> bool:
    """Whether ``name`` is registered and can run here (loads that solver only)."""
    return name in _entry_points() and solver_info(name).available


def get_solver(name: str) -> type[Solver]:
    """The solver class registered as ``name`` (loads that entry point only).

    Raises
    ------
    UnknownSolver
        When no solver has that name (the message lists the valid names).
    SolverUnavailable
        When it is registered but cannot run here (the message says why).
    """
    info = solver_info(name)
    if not info.available or info.solver is None:
        raise SolverUnavailable(f"solver {name!r} cannot run here: {info.reason}")
    return info.solver


def instantiate(solver: str | type[Solver] | Solver) -> Solver:
    """A Solver instance from a registered name, a Solver class or an instance."""
    if isinstance(solver, Solver):
        return solver
    if isinstance(solver, type) and issubclass(solver, Solver):
        reason = solver.unavailable_reason()
        if reason:
            raise SolverUnavailable(f"solver {solver.name!r} cannot run here: {reason}")
        return solver()
    if isinstance(solver, str):
        return get_solver(solver)()
    raise InvalidProblem(
        f"solver must be a name or a relest_opt.Solver, got {type(solver).__name__}"
    )
