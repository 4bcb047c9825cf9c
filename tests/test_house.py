"""The house: wings that import only downwards, a lazy registry, and the old import paths."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import relest_opt as ro

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "relest_opt"
SOLVERS = ROOT / "solvers"
# what each wing may import from the package (besides itself and the top-level names)
ALLOWED = {
    "core": {"core"},
    "graphs": {"core", "graphs"},
    "kit": {"core", "graphs", "kit"},
    "bench": {"core", "graphs", "datasets", "bench"},
    "datasets": {"core", "graphs", "datasets"},
    "quality": {"core", "graphs", "quality"},
    "parallel": {"core", "graphs", "kit", "parallel"},
    "reports": {"core", "graphs", "datasets", "bench", "kit", "quality", "reports"},
}
BACKENDS = ("cvxpy", "casadi", "pyamg", "clarabel", "osqp", "scs", "matplotlib")


def _module_name(path: Path) -> str:
    if path.is_relative_to(SOLVERS):
        parts = ["relest_opt", "solvers", *path.relative_to(SOLVERS).with_suffix("").parts]
    else:
        parts = ["relest_opt", *path.relative_to(PACKAGE).with_suffix("").parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, top_level_only: bool) -> list[tuple[str, list[str]]]:
    """``(module, names)`` for every ``import``/``from ... import`` of ``path``."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found = []
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module:
            found.append((node.module, [alias.name for alias in node.names]))
        elif isinstance(node, ast.Import):
            found += [(alias.name, []) for alias in node.names]
    return found


def _sources() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py")) + sorted(SOLVERS.glob("*.py"))


def _import_graph(top_level_only: bool) -> dict[str, set[str]]:
    """Module -> the package's modules it imports. ``from package import name`` is an edge to
    the submodule ``name`` where it is one (it runs only the submodule), to the package
    otherwise; an old path of ``_moved.MOVED`` is the module it forwards to."""
    from relest_opt._moved import MOVED

    modules = {_module_name(path): path for path in _sources()}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        edges = set()
        for module, names in _imports(path, top_level_only=top_level_only):
            module = MOVED.get(module, module)
            submodules = {MOVED.get(f"{module}.{n}", f"{module}.{n}") for n in names}
            submodules &= set(modules)
            edges |= submodules
            if module in modules and (len(submodules) < len(names) or not names):
                edges.add(module)
        graph[name] = edges - {name}
    return graph


def _first_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` as a path that ends where it starts, or None."""
    state: dict[str, str] = {}  # "open" while on the current path, "done" after

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = "open"
        for target in sorted(graph[node]):
            if state.get(target) == "open":
                return [*path[path.index(target) :], target]
            if target not in state and (cycle := visit(target, [*path, target])):
                return cycle
        state[node] = "done"
        return None

    for name in sorted(graph):
        if name not in state and (cycle := visit(name, [name])):
            return cycle
    return None


def test_no_import_cycle_inside_the_package():
    cycle = _first_cycle(_import_graph(top_level_only=True))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize("wing", sorted(ALLOWED))
def test_each_wing_imports_only_the_wings_below_it(wing):
    for path in sorted((PACKAGE / wing).rglob("*.py")):
        for module, _ in _imports(path, top_level_only=False):
            parts = module.split(".")
            if parts[0] == "relest_opt" and len(parts) > 1:
                assert parts[1] in ALLOWED[wing], f"{path.name} imports {module}"


def test_solvers_use_only_public_names():
    for path in sorted(SOLVERS.glob("*.py")):
        for module, names in _imports(path, top_level_only=False):
            if module.split(".")[0] != "relest_opt":
                continue
            private = [n for n in [*module.split("."), *names] if n.startswith("_")]
            assert not private, f"{path.name} imports private {private} from {module}"


def test_one_solve_in_a_fresh_process_imports_no_other_backend():
    code = (
        "import sys, relest_opt as ro\n"
        "prob = ro.Problem.simulate(ro.topologies.ring(8), seed=0)\n"
        "assert ro.solve(prob, 'pinv').converged\n"
        f"print(','.join(m for m in {BACKENDS!r} if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ""


def test_getting_one_solver_loads_one_entry_point():
    ro.refresh_registry()
    ro.get_solver("sparse-direct")
    from relest_opt.core import registry

    assert registry.solver_info.cache_info().currsize == 1
    assert len(ro.available_solvers()) > 20  # listing loads them all
    ro.refresh_registry()


def test_old_import_paths_keep_working():
    from relest_opt.edges import index_from_spec
    from relest_opt.solver import solve
    from relest_opt.topologies import paper_cayley36

    from relest_opt.testing import check_solver

    assert index_from_spec("ring:5").n == 5 and solve is ro.solve
    assert check_solver is ro.kit.check_solver and paper_cayley36().number_of_nodes() == 36
    assert ro.spectral.diameter_rate_bound(3, 2) == pytest.approx(0.5)
    assert ro.topologies is ro.graphs
    from relest_opt.core.environment import machine_info  # moved to bench/
    from relest_opt.core.solver import Solver  # core/interface.py now
    from relest_opt.core.tables import format_table  # moved to kit/

    assert machine_info is ro.bench.environment.machine_info
    assert format_table is ro.kit.tables.format_table and Solver is ro.Solver


def test_python_dash_m_runs_the_command_line():
    result = subprocess.run(
        [sys.executable, "-m", "relest_opt", "--version"], capture_output=True, text=True
    )
    assert result.returncode == 0 and result.stdout.startswith("relest-opt ")


def test_no_import_cycle_even_through_function_level_imports():
    """Every import counts, those inside functions (and under ``if TYPE_CHECKING``) too: they
    run at call time, or say what a module needs, and a circle through them is a circle in the
    design even when Python survives it. ``from package import
    name`` is an edge to the submodule ``name`` where it is one, to the package otherwise
    (a package's ``__init__`` importing its submodules is no circle with a submodule importing
    a sibling); an old path of ``_moved.MOVED`` is the module it forwards to. The top-level
    package (the facade, ``relest_opt/__init__.py``) is a node like any other: nothing it
    loads imports it back (the solvers import it, but it reaches them only through entry
    points, which no import statement names).
    """
    graph = _import_graph(top_level_only=False)
    assert "relest_opt.core.problem" in graph and "relest_opt" in graph
    cycle = _first_cycle(graph)
    assert cycle is None, "import cycle (function-level imports included): " + " -> ".join(cycle)


def test_no_solver_name_in_the_core():
    """The core knows solvers by what their classes declare (``accepts_anchors``,
    ``reference``, ...), never by name: no string literal of ``relest_opt/core/*.py`` outside
    the docstrings (whose ``>>>`` examples may well call ``ro.solve(prob, "sparse-direct")``)
    equals a registered solver name (pyproject.toml's entry points).

    Two solver names are also ordinary words of the core: ``auto`` an option value
    (``scale="auto"``, ``method="auto"``, ``max_iter="auto"``) and ``g2o`` a file format
    (``core.files``). Those two are flagged only where they stand for a solver: an argument of
    a call that takes a solver name, or a value compared with a ``.name``. Every other solver
    name is flagged wherever it appears.
    """
    import tomllib

    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    names = set(table["relest_opt.solvers"])
    other_meanings = {"auto", "g2o"}
    assert other_meanings <= names and len(names) > 20
    takes_a_name = {"solve", "get_solver", "instantiate", "solver_info", "is_available"}
    found = []
    for path in sorted((PACKAGE / "core").glob("*.py")):
        tree = ast.parse(path.read_text())
        docstrings, as_solver = set(), set()
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (
                isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
            ):
                docstrings.add(id(body[0].value))
            if isinstance(node, ast.Call):
                called = getattr(node.func, "id", None) or getattr(node.func, "attr", None)
                if called in takes_a_name:
                    as_solver |= {id(a) for a in [*node.args, *(k.value for k in node.keywords)]}
            elif isinstance(node, ast.Compare):
                operands = [node.left, *node.comparators]
                if any(isinstance(o, ast.Attribute) and o.attr == "name" for o in operands):
                    for operand in operands:
                        as_solver |= {id(e) for e in getattr(operand, "elts", [operand])}
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Constant)
                and node.value in names
                and id(node) not in docstrings
                and (node.value not in other_meanings or id(node) in as_solver)
            ):
                found.append(f"{path.name}:{node.lineno}: {node.value!r}")
    assert not found, "solver names in the core: " + ", ".join(found)


EXPERIMENTS = (
    "solve",
    "spectral_summary",
    "uncertainty",
    "covariance",
    "diagnose",
    "run_isolated",
    "run_sweep",
    "run",
    "Popen",
    "check_output",
)
RUNNING_MODULES = ("relest_opt.core.solve", "relest_opt.bench.measures", "relest_opt.bench.runner")


def _runs_solvers(path: Path) -> list[str]:
    """What in ``path`` runs an experiment: a call of ``solve`` (``ro.solve``, an imported
    ``solve``) or of the other computations the reports once made themselves (spectra,
    uncertainty, diagnostics), of the runner or of a process (``subprocess.run``), or an
    import of the modules that run them."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in EXPERIMENTS:
                found.append(f"line {node.lineno}: calls {name}")
        elif isinstance(node, ast.ImportFrom) and any(
            node.module == m or str(node.module).startswith(f"{m}.") for m in RUNNING_MODULES
        ):
            found.append(f"line {node.lineno}: imports {node.module}")
    return found


def test_report_modules_render_records_and_run_nothing():
    for path in sorted((PACKAGE / "reports").glob("*.py")):
        found = _runs_solvers(path)
        assert not found, f"reports/{path.name} must render records only: {found}"
    assert _runs_solvers(PACKAGE / "bench" / "measures" / "distributed.py")  # the rule can fail
