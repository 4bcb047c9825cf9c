"""The project's own exceptions.

Every bad input is refused with :class:`InvalidProblem` (a ``ValueError``) before any work
starts; its message names the problem and how to fix it. Failures that happen while a solver
runs are :class:`SolverFailed`; a solver whose package is missing is :class:`SolverUnavailable`;
a file or store that cannot be written (no space, read-only) is :class:`CannotWrite`.
"""

from __future__ import annotations


class RelestError(Exception):
    """Base class of every error raised by relest-opt."""


class InvalidProblem(RelestError, ValueError):
    """Bad input: a graph, measurement, option or name that cannot be used as given."""


class UnknownSolver(InvalidProblem):
    """A solver name that is not registered."""


class InvalidOption(InvalidProblem):
    """A solver option that is unknown or out of range."""


class SolverUnavailable(RelestError):
    """A registered solver whose backend package cannot be imported on this machine."""


class SolverFailed(RelestError):
    """A solver backend raised or crashed while building or solving."""


class CannotWrite(RelestError):
    """A file or store that cannot be written as asked: no space left on its device, a
    read-only file system, an output that is one of the inputs."""


class RelestWarning(UserWarning):
    """Base class of every warning relest-opt issues."""


class PrecisionWarning(RelestWarning):
    """Data at or beyond what float64 resolves (e.g. weights spread over 1e16 or more)."""
