"""A third-party solver added by an entry point and nothing else."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import relest_opt as ro
from relest_opt.core.registry import refresh_registry
from relest_opt.kit import check_solver

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "writing-a-solver.md"


def _guide_plugin() -> str:
    """The first solver of docs/writing-a-solver.md, so that the guide stays true."""
    section = GUIDE.read_text().split("## The smallest solver", 1)[1]
    return section.split("```python", 1)[1].split("```", 1)[0]


PLUGIN = _guide_plugin()
BROKEN = "broken-plugin = relest_demo_missing_module:Nothing\n"


def _distribution(root, name, module_source, entry_points):
    package = root / name
    package.mkdir()
    (package / "__init__.py").write_text(module_source)
    info = root / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[relest_opt.solvers]\n{entry_points}")


@pytest.fixture
def plugin_path(tmp_path):
    _distribution(
        tmp_path, "relest_demo_plugin", PLUGIN, "my-minres = relest_demo_plugin:Minres\n" + BROKEN
    )
    sys.path.insert(0, str(tmp_path))
    refresh_registry()
    yield tmp_path
    sys.path.remove(str(tmp_path))
    for module in [m for m in sys.modules if m.startswith("relest_demo_plugin")]:
        del sys.modules[module]
    refresh_registry()


def test_an_installed_entry_point_becomes_a_solver(plugin_path):
    assert "my-minres" in ro.available_solvers()
    prob = ro.Problem.simulate(ro.graphs.erdos_renyi(25, 0.3, seed=1), seed=0)
    sol = ro.solve(prob, "my-minres")
    assert sol.converged
    assert ro.agreement(prob, ro.solve(prob, "pinv"), sol).agree
    check_solver("my-minres")


def test_a_broken_plugin_is_listed_unavailable_not_fatal(plugin_path):
    info = ro.registry()["broken-plugin"]
    assert not info.available and "ModuleNotFoundError" in info.reason
    with pytest.raises(ro.SolverUnavailable, match="broken-plugin"):
        ro.solve(ro.Problem.simulate(ro.graphs.ring(5)), "broken-plugin")


def test_the_cli_of_a_fresh_process_sees_the_plugin(plugin_path):
    env = {**os.environ, "PYTHONPATH": str(plugin_path)}
    result = subprocess.run(
        [sys.executable, "-m", "relest_opt.cli", "solvers"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    assert "my-minres" in result.stdout and "MINRES" in result.stdout
    assert "broken-plugin" in result.stdout


def test_without_the_plugin_it_is_gone():
    assert "my-minres" not in ro.available_solvers()
