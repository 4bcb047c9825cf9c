"""The conformance kit for a plug-in's own test suite: a pytest plug-in.

Installing relest-opt registers this module with pytest (entry point ``pytest11``), so any test
suite can ask for the ``conformance`` fixture, or call :func:`assert_conforms` directly::

    def test_my_solver_conforms(conformance):
        conformance("my-minres")                  # a registered name
        conformance(MyMinres, {"tol": 1e-10})     # or a class, with options

A failure prints the whole report (every check, its verdict and why), not a traceback. The
checks are those of :func:`relest_opt.kit.check_solver`, the battery every built-in solver
passes; ``relest-opt check NAME`` runs them from the command line.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import pytest

from relest_opt.core.interface import Solver
from relest_opt.kit.conformance import ConformanceReport, check_solver


def assert_conforms(
    solver: str | type[Solver] | Solver, options: Mapping[str, Any] | None = None
) -> ConformanceReport:
    """Run the conformance battery on ``solver``; fail the test with the report if a check
    fails (``options``: as :func:`relest_opt.kit.check_solver`)."""
    report = check_solver(solver, options, raise_on_failure=False)
    if not report.passed:
        names = ", ".join(r.name for r in report.failures)
        pytest.fail(f"{report.solver} failed {names}\n{report}", pytrace=False)
    return report


@pytest.fixture
def conformance() -> Callable[..., ConformanceReport]:
    """:func:`assert_conforms`, as a fixture."""
    return assert_conforms
