"""Options declared as data: merged, checked, described and fed to the conformance kit."""

import json
from typing import ClassVar

import numpy as np
import pytest

import relest_opt as ro
from relest_opt import options
from relest_opt.cli import main


def test_the_schema_refuses_unknown_and_out_of_range_values_naming_what_it_accepts():
    prob = ro.Problem.simulate(ro.graphs.ring(7), seed=0)
    with pytest.raises(ro.InvalidOption, match=r"eta=1\.5 .* 'optimal' or a number in \[0, 1\)"):
        ro.solve(prob, "sigma-eta", eta=1.5)
    with pytest.raises(ro.InvalidOption, match="one of 'jacobi', 'none'"):
        ro.solve(prob, "cg", preconditioner="ilu")
    with pytest.raises(ro.InvalidOption, match="an integer >= 1"):
        ro.solve(prob, "sigma0", check_every=0)
    with pytest.raises(ro.InvalidOption, match=r"accepted options: .*eps_abs"):
        ro.solve(prob, "osqp", eps=1e-9)
    assert ro.solve(prob, "osqp", eps_abs=None).status is not None  # None: OSQP's default


@pytest.mark.parametrize(
    ("option", "good", "bad"),
    [
        (options.Positive(1.0), [1, 2.5], [0, -1.0, float("inf"), "x", True]),
        (options.Count(0, low=1), [1, np.int64(3)], [0, 1.5, True, "2"]),
        (options.Number(0.5, low=0, high=1, high_open=True), [0, 0.999], [1, -0.1, float("nan")]),
        (options.Choice("a", choices=("a", "b")), ["b"], ["c", 1]),
        (options.Flag(False), [True, np.bool_(False)], [1, "yes"]),
        (options.Backend(None), [{}, {"eps": 1}], [3, "eps=1"]),
        (options.Count("auto", words=("auto",), low=1), ["auto", 2], ["fast", 0]),
    ],
)
def test_each_kind_accepts_and_refuses_as_it_says(option, good, bad):
    for value in good:
        option.check("s", "k", value)
    for value in [*bad, *option.refused()]:
        with pytest.raises(ro.InvalidOption, match=r"s: k=.* not accepted.*must be"):
            option.check("s", "k", value)


def test_vector_options_are_checked_against_the_problem():
    prob = ro.Problem.simulate(ro.graphs.ring(5), seed=0)
    with pytest.raises(ro.InvalidOption, match="x0 has shape"):
        ro.solve(prob, "sigma-eta", x0=np.zeros(3))
    x = ro.solve(prob, "sigma-eta", x0=np.ones(5), max_iter=0).x
    assert np.array_equal(x, np.ones(5))


def test_defaults_alone_still_declare_a_solver_and_keep_inherited_checks():
    base = ro.get_solver("sigma-eta")

    class Slow(base):
        name = "slow-sigma-eta"
        defaults: ClassVar[dict] = {**base.defaults, "max_iter": 7}

    assert Slow.schema["max_iter"].default == 7 and isinstance(Slow.schema["tol"], options.Number)
    prob = ro.Problem.simulate(ro.graphs.ring(5), seed=0)
    assert ro.solve(prob, Slow).iterations <= 7
    with pytest.raises(ro.InvalidOption, match="tol"):
        ro.solve(prob, Slow, tol=-1)


def test_the_command_line_lists_a_solvers_options(capsys):
    assert main(["solvers", "--options", "sigma-eta"]) == 0
    out = capsys.readouterr().out
    assert "eta" in out and "'optimal' or a number in [0, 1)" in out and "check_every" in out
    assert main(["solvers", "--options", "osqp", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {row["name"] for row in data["options"]} >= {"eps_abs", "eps_rel", "tol"}


def test_one_option_syntax_on_every_command(capsys):
    solve = ["solve", "--graph", "ring:9", "--solver", "cg", "-o", "cg.max_iter=1", "--json"]
    assert main(solve) == 1  # one CG iteration: not converged, so the command says it failed
    assert json.loads(capsys.readouterr().out)["options"]["max_iter"] == 1
    argv = ["compare", "--graph", "ring:9", "--solver", "pinv", "--solver", "sigma-eta"]
    assert main([*argv, "-o", "max_iter=3", "--json"]) == 0  # only sigma-eta takes max_iter
    rows = {r["solver"]: r for r in json.loads(capsys.readouterr().out)["comparisons"][0]["rows"]}
    assert rows["sigma-eta"]["status"] == "not_converged" and rows["sigma-eta"]["iterations"] == 3
    assert rows["pinv"]["status"] == "converged"
    assert options.parse_assignments(["a=1", "x.y.b=none"]) == {None: {"a": 1}, "x.y": {"b": None}}


def test_the_one_call_checks_of_the_first_version_still_work():
    assert options.positive("s", "tol", 2) == 2.0 and options.count("s", "n", 3, low=1) == 3
    assert options.flag("s", "f", True) is True and options.mapping("s", "m", None) == {}
    for call in (
        lambda: options.positive("s", "tol", -1.0),
        lambda: options.count("s", "n", 0, low=1),
        lambda: options.flag("s", "f", "yes"),
        lambda: options.mapping("s", "m", 3),
    ):
        with pytest.raises(ro.InvalidOption, match=r"^s: "):
            call()


def test_solve_takes_an_accuracy_tier_as_the_cli_does():
    """``accuracy="high"`` starts from the solver's tight options (OSQP's defaults stop at
    eps 1e-3, short of the core's 1e-8), and the caller's own options go on top."""
    prob = ro.Problem.simulate(ro.graphs.ring(30), seed=0)
    assert ro.solve(prob, "osqp").status is ro.Status.INACCURATE
    high = ro.solve(prob, "osqp", accuracy="high")
    assert (
        high.converged and high.options["eps_abs"] == ro.get_solver("osqp").tight_options["eps_abs"]
    )
    mine = ro.solve(prob, "osqp", accuracy="high", eps_abs=1e-9)
    assert mine.options["eps_abs"] == 1e-9
    with pytest.raises(ro.InvalidOption, match="accuracy tier must be one of"):
        ro.solve(prob, "osqp", accuracy="ultra")
