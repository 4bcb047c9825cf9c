"""The framework backends: formulations, honest statuses, errors, missing packages."""

import sys

import numpy as np
import pytest

import relest_opt as ro
from relest_opt.bench.compare import compare
from relest_opt.core.registry import refresh_registry

FRAMEWORKS = [
    "cvxpy-clarabel",
    "cvxpy-osqp",
    "cvxpy-scs",
    "clarabel",
    "osqp",
    "casadi-ipopt",
    "casadi-osqp",
    "casadi-qpoases",
    "casadi-highs",
    "casadi-proxqp",
    "casadi-daqp",
]


@pytest.fixture(scope="module")
def problem():
    return ro.Problem.simulate(ro.graphs.erdos_renyi(30, 0.2, seed=4), seed=3)


def test_all_frameworks_are_registered_with_name_and_version():
    info = ro.registry()
    for name in FRAMEWORKS:
        assert info[name].available, info[name].reason
        cls = info[name].solver
        assert cls.backend_version() not in ("", "unknown")


@pytest.mark.parametrize("formulation", ["quad_form", "sum_squares"])
def test_cvxpy_formulations_give_the_minimum_norm_optimum(problem, formulation):
    ref = ro.solve(problem, "pinv")
    sol = ro.solve(problem, "cvxpy-clarabel", formulation=formulation)
    assert sol.converged and sol.info["formulation"] == formulation
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-8)  # raw: same gauge, no offset


def test_bad_backend_options(problem):
    with pytest.raises(ro.InvalidOption, match="formulation"):
        ro.solve(problem, "cvxpy-osqp", formulation="lp")
    with pytest.raises(ro.InvalidOption, match="eps_abs"):
        ro.solve(problem, "osqp", eps_abs=-1e-3)
    with pytest.raises(ro.InvalidOption, match="tol_gap_abs"):
        ro.solve(problem, "clarabel", tol_gap_abs=0.0)
    with pytest.raises(ro.InvalidOption, match="backend_options"):
        ro.solve(problem, "casadi-osqp", backend_options=[1, 2])
    with pytest.raises(ro.InvalidOption, match="does not accept"):
        ro.solve(problem, "clarabel", eps_abs=1e-6)  # an OSQP setting, not Clarabel's
    # keys inside pass-through dicts are judged by the backend, which names them
    with pytest.raises(ro.SolverFailed, match="bogus"):
        ro.solve(problem, "cvxpy-osqp", solver_options={"bogus": 1})
    with pytest.raises(ro.SolverFailed, match="bogus"):
        ro.solve(problem, "casadi-osqp", backend_options={"bogus": 1})


def test_default_tolerances_are_not_silently_tightened(problem):
    sol = ro.solve(problem, "osqp")
    assert sol.backend_status == "solved"  # OSQP is content at eps = 1e-3 ...
    assert sol.status is ro.Status.INACCURATE  # ... the core is not
    tight = ro.solve(problem, "osqp", eps_abs=1e-10, eps_rel=1e-10, polishing=True)
    assert tight.converged


def test_a_budget_too_small_is_reported(problem):
    sol = ro.solve(problem, "osqp", max_iter=1, eps_abs=1e-12, eps_rel=1e-12)
    assert sol.status is ro.Status.NOT_CONVERGED
    assert sol.backend_status == "maximum iterations reached"
    ipopt = ro.solve(problem, "casadi-ipopt", backend_options={"ipopt.max_iter": 0})
    assert ipopt.status is ro.Status.NOT_CONVERGED
    assert ipopt.backend_status == "Maximum_Iterations_Exceeded"


def test_a_backend_that_crashes_or_returns_nan(problem, monkeypatch):
    import osqp

    original = osqp.OSQP.solve

    def nan_solve(self, *args, **kwargs):
        result = original(self, *args, **kwargs)
        result.x[:] = np.nan
        return result

    monkeypatch.setattr(osqp.OSQP, "solve", nan_solve)
    assert ro.solve(problem, "osqp").status is ro.Status.DIVERGED

    def crash(self, *args, **kwargs):
        raise RuntimeError("simulated native failure")

    monkeypatch.setattr(osqp.OSQP, "solve", crash)
    with pytest.raises(ro.SolverFailed, match="simulated native failure"):
        ro.solve(problem, "osqp")


def test_a_missing_package_makes_its_solvers_unavailable(problem, monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxpy", None)  # import cvxpy now raises ImportError
    refresh_registry()
    try:
        info = ro.registry()["cvxpy-osqp"]
        assert not info.available and "cannot import cvxpy" in info.reason
        assert "osqp" in ro.available_solvers()
        rows = {r.solver: r for r in compare(problem).rows}
        assert rows["cvxpy-scs"].status == "unavailable"
        assert rows["clarabel"].status == "converged"
        with pytest.raises(ro.SolverUnavailable, match="cannot import cvxpy"):
            ro.solve(problem, "cvxpy-clarabel")
    finally:
        monkeypatch.undo()
        refresh_registry()
