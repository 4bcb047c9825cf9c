"""The entry-point registry and the command line."""

import json
import subprocess
import sys

import pytest

import relest_opt as ro
from relest_opt.cli import main

BUILT_IN = {"pinv", "sparse-direct", "sigma0", "sigma-eta"}


def test_built_in_solvers_come_from_entry_points():
    info = ro.registry()
    assert set(info) >= BUILT_IN
    for name in BUILT_IN:
        assert info[name].source.startswith("relest_opt.solvers.")
        assert info[name].available
    assert set(ro.available_solvers()) >= BUILT_IN


def test_cli_solvers_and_spectral(capsys):
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    assert "sparse-direct" in out and "available" in out
    assert main(["spectral", "--graph", "complete:36", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["eta_star"] == pytest.approx(1 / 36)


def test_cli_solve_and_compare(capsys):
    assert (
        main(
            [
                "solve",
                "--graph",
                "paper-regular8",
                "--solver",
                "sigma-eta",
                "-o",
                "max_iter=500",
                "--json",
            ]
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["converged"] and data["iterations"] <= 500
    assert main(["compare", "--graph", "paper-bipartite5", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    rows = {r["solver"]: r for r in data["comparisons"][0]["rows"]}
    assert rows["sigma0"]["status"] == "not_converged" and rows["sigma0"]["agree"] is False
    assert rows["sigma-eta"]["agree"] and abs(rows["sigma-eta"]["gauge_offset"]) > 1e-3
    assert data["machine"]["versions"]["numpy"]
    assert main(["compare", "--graph", "ring:8"]) == 0
    out = capsys.readouterr().out
    assert "gauge offset" in out and "reference: pinv" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["solve", "--graph", "ring:9", "--solver", "nope"], "unknown solver"),
        (["solve", "--graph", "ring:9", "--solver", "sigma-eta", "-o", "eta=2"], "eta=2"),
        (["spectral", "--graph", "er:36"], "does not fit"),
        (["spectral", "--graph", "circulant:10:abc"], "wrong type"),
        (["spectral", "--graph", "er:36:0.2:seed=x"], "er:N:P:[seed=...]"),
        (["compare", "-o", "max_iter"], "[SOLVER.]KEY=VALUE"),
        (["compare", "--solver", "pinv", "-o", "osqp.eps_abs=1e-9"], "does not run"),
        (["compare", "--solver", "pinv", "--solver", "cg", "-o", "eta=0.5"], "accepts option"),
        (["solve", "--graph", "ring:9", "--solver", "cg", "-o", "osqp.eps_abs=1"], "does not run"),
    ],
)
def test_cli_errors_are_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err


def test_console_script_runs_without_traceback():
    result = subprocess.run(
        [sys.executable, "-m", "relest_opt.cli", "solve", "--graph", "path:1", "--solver", "pinv"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and "path" in result.stderr
