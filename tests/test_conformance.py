"""The conformance kit passes every registered solver and rejects wrong ones."""

import inspect
import textwrap
from typing import ClassVar

import numpy as np
import pytest

import relest_opt as ro
from relest_opt import Outcome, Solver
from relest_opt.kit import ConformanceError, check_solver


@pytest.mark.parametrize("name", ro.available_solvers())
def test_every_registered_solver_conforms(name):
    # each solver's tight_options and expected_failures are declared on its class
    report = check_solver(name)
    assert report.passed and len(report.results) == 11, str(report)


def test_an_expected_failure_that_passes_fails_the_battery():
    class Overcautious(ro.get_solver("sparse-direct")):
        name = "overcautious"
        expected_failures: ClassVar[dict] = {"agrees-regular": "claimed without reason"}

    stale = check_solver(Overcautious, raise_on_failure=False)
    assert {r.name for r in stale.failures} == {"agrees-regular"}
    assert "UNEXPECTED PASS" in str(stale)


def test_osqp_at_its_default_tolerance_is_reported_inaccurate_not_converged():
    report = check_solver("osqp", {}, raise_on_failure=False)
    failed = {r.name for r in report.failures}
    assert "agrees-regular" in failed
    assert "inaccurate" in next(r.detail for r in report.failures if r.name == "agrees-regular")


class Zeros(Solver):
    """Returns zeros and claims success."""

    name = "zeros"
    backend = "numpy"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        return Outcome(x=np.zeros(problem.n), claimed_converged=True, backend_status="optimal")


class LaxJudge(Zeros):
    """Claims convergence it did not reach, and loosens the core's check to get away with it."""

    name = "lax"

    def residual_tol(self, options):
        return float("inf")


class Shifted(Solver):
    """The right answer plus a constant, while declaring the minimum-norm gauge."""

    name = "shifted"
    backend = "numpy"

    def build(self, problem, options):
        return ro.get_solver("sparse-direct")().build(problem, options)

    def run(self, problem, model, options):
        return Outcome(
            x=model.solve(0.5 * problem.normal.xt) + 1.0,
            claimed_converged=True,
            backend_status="ok",
        )


class Noisy(Shifted):
    """Nondeterministic: a tiny random perturbation of the right answer."""

    name = "noisy"

    def run(self, problem, model, options):
        x = model.solve(0.5 * problem.normal.xt)
        jitter = np.random.default_rng().normal(scale=1e-3, size=problem.n)
        return Outcome(x=x + jitter - jitter.mean(), claimed_converged=True, backend_status="ok")


class Permissive(Shifted):
    """Accepts a negative tolerance."""

    name = "permissive"
    defaults: ClassVar[dict] = {"tol": 1e-8}

    def run(self, problem, model, options):
        return Outcome(
            x=model.solve(0.5 * problem.normal.xt), claimed_converged=True, backend_status="ok"
        )


@pytest.mark.parametrize(
    ("solver", "expected"),
    [
        (Zeros, {"agrees-regular", "agrees-weighted", "agrees-labels", "bipartite"}),
        (LaxJudge, {"agrees-regular", "agrees-non-regular", "agrees-one-way"}),
        (Shifted, {"gauge"}),
        (Noisy, {"deterministic", "agrees-regular"}),
        (Permissive, {"refuses-bad-input"}),
    ],
)
def test_the_kit_rejects_wrong_solvers(solver, expected):
    report = check_solver(solver, raise_on_failure=False)
    failed = {r.name for r in report.failures}
    assert expected <= failed, str(report)
    with pytest.raises(ConformanceError) as info:
        check_solver(solver)
    for name in expected:
        assert name in str(info.value)


pytest_plugins = ["pytester"]


def test_relest_opt_check_runs_the_kit_and_exits_by_its_verdict(capsys, monkeypatch, tmp_path):
    from relest_opt.cli import main

    assert main(["check", "pinv"]) == 0
    assert "pinv: all checks passed" in capsys.readouterr().out
    (tmp_path / "wrong_plugin.py").write_text("from tests.test_conformance import Zeros, Shifted\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert main(["check", "wrong_plugin:Zeros", "wrong_plugin:Shifted"]) == 1
    out = capsys.readouterr().out
    assert "zeros: FAILED: agrees-regular" in out and "shifted: FAILED: gauge" in out
    assert main(["check", "pinv", "no-such-solver"]) == 2  # refused before any check runs
    assert "unknown solver" in capsys.readouterr().err


def test_a_plugins_own_suite_uses_the_conformance_fixture(pytester):
    zeros = inspect.getsource(Zeros)  # the wrong solver above, as a plug-in's own module has it
    pytester.makepyfile(
        "import numpy as np\nfrom relest_opt import Outcome, Solver\n\n"
        + zeros
        + textwrap.dedent(
            """
            def test_pinv(conformance):
                assert conformance("pinv").passed

            def test_zeros(conformance):
                conformance(Zeros)
            """
        )
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*zeros failed agrees-regular*"])
