"""Accuracy tiers (issue 15): each solver's settings per tier, in compare, solve and sweeps."""

import json

import pytest

import relest_opt as ro
from relest_opt.bench.compare import compare
from relest_opt.bench.sweep import InvalidDefinition, parse_definition
from relest_opt.cli import main
from relest_opt.core.interface import LOW_RESIDUAL_TOL

QP = ("osqp", "cvxpy-osqp", "cvxpy-scs", "casadi-osqp", "casadi-highs", "casadi-proxqp")


def test_tiers_default_to_the_backends_defaults_the_tight_settings_and_a_looser_check():
    osqp = ro.get_solver("osqp")
    assert osqp.tier_options("default") == {}
    assert osqp.tier_options("high") == dict(osqp.tight_options)
    assert osqp.tier_options("low") == {"tol": LOW_RESIDUAL_TOL}

    class Declared(ro.Solver):
        name = "declared"
        schema = {"tol": ro.kit.TOL_OPTION}  # noqa: RUF012
        accuracy_tiers = {"low": {"tol": 1e-3}}  # noqa: RUF012

        def build(self, problem, options):
            return None

        def run(self, problem, model, options):
            raise AssertionError

    assert Declared.tier_options("low") == {"tol": 1e-3}
    with pytest.raises(ro.InvalidOption, match="accuracy tier must be one of"):
        osqp.tier_options("medium")


def test_the_high_tier_makes_every_qp_backend_converge_where_its_defaults_do_not():
    problem = ro.Problem.simulate(ro.graphs.from_spec("paper-regular8"), seed=0)
    names = [name for name in QP if ro.registry()[name].available]
    default = {r.solver: r for r in compare(problem, names).rows}
    high = compare(problem, names, accuracy="high")
    assert high.accuracy == "high"
    assert all(r.status == "converged" and r.success for r in high.rows), [
        (r.solver, r.status, r.note) for r in high.rows
    ]
    assert default["osqp"].status == "inaccurate"  # eps_abs = 1e-3 by default


def test_cli_accuracy_on_compare_and_solve(capsys):
    argv = ["compare", "--graph", "ring:12", "--solver", "osqp", "--accuracy", "high", "--json"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)["comparisons"][0]
    assert result["accuracy"] == "high" and result["rows"][0]["status"] == "converged"
    assert main(["solve", "--graph", "ring:12", "--solver", "osqp", "--accuracy", "high"]) == 0
    assert main(["solve", "--graph", "ring:12", "--solver", "osqp"]) == 1  # inaccurate
    capsys.readouterr()


def test_a_sweep_runs_every_entry_at_each_tier():
    base = {"name": "t", "graphs": [{"family": "ring", "spec": "ring:{n}", "sizes": [10]}]}
    definition = parse_definition(
        {
            **base,
            "accuracy": ["default", "high"],
            "solvers": [{"name": "osqp"}, {"name": "cg", "accuracy": "low"}],
        }
    )
    entries = {s.label: s.options for s in definition.solvers}
    assert entries == {
        "osqp@default": {},
        "osqp@high": dict(ro.get_solver("osqp").tight_options),
        "cg": {"tol": LOW_RESIDUAL_TOL},
    }
    with pytest.raises(InvalidDefinition, match="accuracy must be a list of distinct tiers"):
        parse_definition({**base, "accuracy": ["best"], "solvers": [{"name": "cg"}]})
    with pytest.raises(InvalidDefinition, match="accuracy must be one of"):
        parse_definition({**base, "solvers": [{"name": "cg", "accuracy": "best"}]})
