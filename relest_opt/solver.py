"""The Solver interface, the registry of solvers, and :func:`solve`.

A solver is a small class: it checks its options, ``build``\\s a model from a
:class:`~relest_opt.problem.Problem` (timed as build time: set-up, factorization,
canonicalization) and ``run``\\s it (timed as solve time), returning an :class:`Outcome` with
what it computed and whether *it* thinks it converged. The core then measures the residual
``||2 L x - x~|| / ||x~||`` itself and sets the :class:`Status`: a solver's word alone never
makes a result "converged".

Solvers are found through the entry-point group ``relest_opt.solvers``; the built-in ones
register there exactly as a third-party plug-in does::

    [project.entry-points."relest_opt.solvers"]
    my-solver = "my_package.module:MySolver"
"""

from __future__ import annotations

import abc
import enum
import functools
import importlib
import importlib.metadata as metadata
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from relest_opt.errors import (
    InvalidOption,
    InvalidProblem,
    RelestError,
    SolverFailed,
    SolverUnavailable,
    UnknownSolver,
)
from relest_opt.problem import Problem

ENTRY_POINT_GROUP = "relest_opt.solvers"
DEFAULT_RESIDUAL_TOL = 1e-8


class Status(str, enum.Enum):
    """What the core concludes about a run."""

    CONVERGED = "converged"  # the solver claims success and the residual check agrees
    NOT_CONVERGED = "not_converged"  # the solver stopped without claiming success
    INACCURATE = "inaccurate"  # the solver claims success, the residual check refutes it
    DIVERGED = "diverged"  # the returned x is not finite

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class Trace:
    """History of an iterative solver: entry ``k`` describes ``x(k * every)``.

    ``every`` is 1 unless the solver checks its iterate only every few steps (the distributed
    schemes' ``check_every``); the last entry may then describe the final iterate.
    """

    cost: np.ndarray
    residual: np.ndarray
    states: np.ndarray | None = None
    every: int = 1


@dataclass(frozen=True)
class Outcome:
    """What a solver's ``run`` returns: its result and its own view of it."""

    x: np.ndarray
    claimed_converged: bool
    backend_status: str
    iterations: int | None = None
    trace: Trace | None = None
    message: str = ""
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Solution:
    """A solver's result as judged by the core.

    ``x`` is exactly what the solver computed (a distributed scheme: its last iterate), in
    the solver's own ``gauge`` (``"min-norm"``: mean zero; ``"free"``: a constant the scheme
    does not pin, e.g. over lossy links; ``"degree-weighted"``: ``d^T x``
    kept at its initial value). Compare solutions with :func:`relest_opt.agreement`.
    """

    solver: str
    x: np.ndarray
    status: Status
    residual: float
    residual_tol: float
    iterations: int | None
    build_time: float
    solve_time: float
    backend: str
    backend_version: str
    backend_status: str
    gauge: str
    options: Mapping[str, Any]
    trace: Trace | None = None
    message: str = ""
    info: Mapping[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def total_time(self) -> float:
        return self.build_time + self.solve_time


class Solver(abc.ABC):
    """Base class of every solver, built-in or plug-in.

    Class attributes
    ----------------
    name
        The registry key (``relest-opt solve --solver NAME``).
    summary
        One line for ``relest-opt solvers``.
    requires
        Modules that must import for the solver to be available.
    backend
        Distribution whose version is reported in each Solution.
    gauge
        ``"min-norm"`` or ``"degree-weighted"`` (see :class:`Solution`).
    converges_on_bipartite
        False for schemes that provably cannot (Sigma_0); the conformance kit then expects an
        honest "not converged" on bipartite graphs instead of agreement.
    defaults
        Every option the solver accepts, with its default; others are refused.
    """

    name: ClassVar[str]
    summary: ClassVar[str] = ""
    requires: ClassVar[tuple[str, ...]] = ()
    backend: ClassVar[str] = "numpy"
    gauge: ClassVar[str] = "min-norm"
    converges_on_bipartite: ClassVar[bool] = True
    defaults: ClassVar[Mapping[str, Any]] = {}

    @classmethod
    def unavailable_reason(cls) -> str | None:
        """Why the solver cannot run here, or None when it can."""
        for module in cls.requires:
            try:
                importlib.import_module(module)
            except Exception as exc:  # any import failure makes the solver unavailable
                return f"cannot import {module} ({type(exc).__name__}: {exc})"
        return None

    @classmethod
    def backend_version(cls) -> str:
        try:
            return metadata.version(cls.backend)
        except metadata.PackageNotFoundError:
            return "unknown"

    def validate(self, problem: Problem, options: dict[str, Any]) -> dict[str, Any]:
        """Check and normalise options before any work; raise InvalidOption. Default: as is."""
        return options

    def residual_tol(self, options: Mapping[str, Any]) -> float:
        """The residual the core requires before it calls a run converged."""
        return float(options.get("tol", DEFAULT_RESIDUAL_TOL))

    @abc.abstractmethod
    def build(self, problem: Problem, options: Mapping[str, Any]) -> Any:
        """Set up (timed as build time) and return whatever ``run`` needs."""

    @abc.abstractmethod
    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        """Solve (timed as solve time)."""


# ---------------------------------------------------------------------- registry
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


@functools.cache
def registry() -> dict[str, SolverInfo]:
    """Every solver registered under the ``relest_opt.solvers`` entry-point group."""
    found: dict[str, SolverInfo] = {}
    for point in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        source = point.value
        if point.name in found:
            continue  # the first distribution to claim a name keeps it
        try:
            cls = point.load()
        except Exception as exc:
            found[point.name] = SolverInfo(
                point.name,
                None,
                f"entry point failed to load ({type(exc).__name__}: {exc})",
                source,
            )
            continue
        if not (isinstance(cls, type) and issubclass(cls, Solver)):
            reason = f"{source} is not a relest_opt.Solver subclass"
        elif getattr(cls, "name", None) != point.name:
            reason = f"entry point {point.name!r} loads a solver named {cls.name!r}"
        else:
            reason = cls.unavailable_reason()
        found[point.name] = SolverInfo(point.name, cls, reason, source)
    return found


def refresh_registry() -> None:
    """Forget the cached registry (after installing a plug-in in a running process)."""
    registry.cache_clear()


def available_solvers() -> list[str]:
    """Names of the registered solvers that can run on this machine."""
    return [name for name, info in registry().items() if info.available]


def get_solver(name: str) -> type[Solver]:
    """The solver class registered as ``name``.

    Raises
    ------
    UnknownSolver
        When no solver has that name (the message lists the valid names).
    SolverUnavailable
        When it is registered but cannot run here (the message says why).
    """
    known = registry()
    if name not in known:
        if not known:
            raise UnknownSolver(
                f"unknown solver {name!r}: no solvers are registered at all; install the "
                "package (pip install -e .) so its entry points exist"
            )
        raise UnknownSolver(f"unknown solver {name!r}; valid solvers: {', '.join(sorted(known))}")
    info = known[name]
    if not info.available or info.solver is None:
        raise SolverUnavailable(f"solver {name!r} cannot run here: {info.reason}")
    return info.solver


# ---------------------------------------------------------------------- solve
def solve(problem: Problem, solver: str | type[Solver] | Solver, **options: Any) -> Solution:
    """Solve ``problem`` with a registered solver (by name) or a Solver class or instance.

    Options are checked against the solver's ``defaults`` before any work starts. The
    returned Solution's status comes from the core's own residual check.

    Examples
    --------
    >>> import relest_opt as ro
    >>> prob = ro.Problem.simulate(ro.topologies.ring(8), seed=1)
    >>> ro.solve(prob, "sparse-direct").converged
    True
    """
    if not isinstance(problem, Problem):
        raise InvalidProblem(
            f"expected a relest_opt.Problem, got {type(problem).__name__}; build one with "
            "Problem.simulate or Problem.from_measurements"
        )
    impl, merged = checked_options(problem, solver, options)
    start = time.perf_counter()
    model = _guarded(impl, "build", impl.build, problem, merged)
    built = time.perf_counter()
    outcome = _guarded(impl, "run", impl.run, problem, model, merged)
    done = time.perf_counter()
    return judge(problem, impl, merged, outcome, built - start, done - built)


def judge(
    problem: Problem,
    impl: Solver,
    options: Mapping[str, Any],
    outcome: Outcome,
    build_time: float,
    solve_time: float,
) -> Solution:
    """Turn a solver's Outcome into a Solution whose status the core has checked."""
    try:
        x = np.asarray(outcome.x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SolverFailed(f"solver {impl.name!r} returned a non-numeric x ({exc})") from exc
    if x.shape != (problem.n,):
        raise SolverFailed(
            f"solver {impl.name!r} returned x of shape {x.shape}, expected ({problem.n},)"
        )
    tol = impl.residual_tol(options)
    message = outcome.message
    with np.errstate(over="ignore", invalid="ignore"):
        residual = problem.relative_residual(x) if np.all(np.isfinite(x)) else float("inf")
    if not np.all(np.isfinite(x)):
        status = Status.DIVERGED
        message = message or "the returned x has NaN or infinite entries"
    elif not np.isfinite(residual):
        status = Status.DIVERGED
        message = message or "the returned x is so large that its residual overflows"
    else:
        if not outcome.claimed_converged:
            status = Status.NOT_CONVERGED
        elif residual <= tol:
            status = Status.CONVERGED
        else:
            status = Status.INACCURATE
            message = (
                f"{message + '; ' if message else ''}the solver reported success but the "
                f"residual {residual:.2e} exceeds {tol:.1e}"
            )
    return Solution(
        solver=impl.name,
        x=x,
        status=status,
        residual=residual,
        residual_tol=tol,
        iterations=outcome.iterations,
        build_time=build_time,
        solve_time=solve_time,
        backend=impl.backend,
        backend_version=impl.backend_version(),
        backend_status=outcome.backend_status,
        gauge=impl.gauge,
        options=dict(options),
        trace=outcome.trace,
        message=message,
        info=dict(outcome.info),
    )


def checked_options(
    problem: Problem, solver: str | type[Solver] | Solver, options: Mapping[str, Any]
) -> tuple[Solver, dict[str, Any]]:
    """The solver instance and its options merged with the defaults and validated for
    ``problem``: what :func:`solve` does before any work (raises InvalidOption)."""
    impl = instantiate(solver)
    return impl, impl.validate(problem, _merge_options(impl, options))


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


def _merge_options(impl: Solver, options: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(impl.defaults))
    if unknown:
        accepted = ", ".join(sorted(impl.defaults)) or "none"
        raise InvalidOption(
            f"solver {impl.name!r} does not accept option(s) {', '.join(unknown)}; "
            f"accepted options: {accepted}"
        )
    return {**impl.defaults, **options}


def _guarded(impl: Solver, phase: str, call: Any, *args: Any) -> Any:
    try:
        return call(*args)
    except RelestError:
        raise
    except MemoryError as exc:
        raise SolverFailed(f"solver {impl.name!r} ran out of memory in {phase}") from exc
    except Exception as exc:
        raise SolverFailed(
            f"solver {impl.name!r} failed in {phase}: {type(exc).__name__}: {exc}"
        ) from exc
