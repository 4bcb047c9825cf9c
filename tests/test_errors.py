"""Every bad input of the foundation issue is refused with InvalidProblem, before any work."""

import networkx as nx
import numpy as np
import pytest

import relest_opt as ro

RING = ro.graphs.ring(5)
GOOD = {(u, v): 0.1 for u, v in RING.edges}


@pytest.mark.parametrize(
    ("graph", "match"),
    [
        (nx.Graph(), "empty"),
        (nx.empty_graph(1), "single node"),
        (nx.Graph([(0, 1), (1, 2), (2, 0), (3, 4)]), r"disconnected \(2 components"),
        (nx.Graph([(0, 1), (1, 1)]), "self-loop"),
        (nx.DiGraph([(0, 1)]), "directed"),
        (nx.MultiGraph([(0, 1), (0, 1)]), "multigraph"),
        ([(0, 1)], "networkx.Graph"),
    ],
)
def test_bad_graphs(graph, match):
    with pytest.raises(ro.InvalidProblem, match=match):
        ro.Problem.simulate(graph)
    with pytest.raises(ro.InvalidProblem, match=match):
        ro.spectral_summary(graph)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({(0, 2): 1.0}, "not an edge"),
        ({(0, "zz"): 1.0}, "node 'zz'"),
        ({(0, 1): float("nan")}, "finite"),
        ({(0, 1): float("inf")}, "finite"),
        ({(0, 1): "abc"}, "not a number"),
        ({(1, 1): 0.0}, "itself"),
        ({(0, 1, 2): 0.0}, "not a pair"),
    ],
)
def test_bad_measurements(change, match):
    with pytest.raises(ro.InvalidProblem, match=match):
        ro.Problem.from_measurements(RING, {**GOOD, **change})


def test_edge_without_measurement():
    partial = dict(list(GOOD.items())[1:])
    with pytest.raises(ro.InvalidProblem, match=r"edge \(0, 1\) has no measurement"):
        ro.Problem.from_measurements(RING, partial)


@pytest.mark.parametrize(
    ("weights", "match"),
    [
        ({k: 1.0 for k in list(GOOD)[1:]}, "no weight"),
        ({**{k: 1.0 for k in GOOD}, (1, 0): 1.0}, "no measurement"),
        ({**{k: 1.0 for k in GOOD}, (0, 1): 0.0}, "> 0"),
        ({**{k: 1.0 for k in GOOD}, (0, 1): -2.0}, "> 0"),
        ({**{k: 1.0 for k in GOOD}, (0, 1): float("nan")}, "finite"),
    ],
)
def test_bad_weights(weights, match):
    with pytest.raises(ro.InvalidProblem, match=match):
        ro.Problem.from_measurements(RING, GOOD, weights)


def test_wrong_lengths():
    with pytest.raises(ro.InvalidProblem, match="5 nodes"):
        ro.Problem.simulate(RING, states=np.zeros(4))
    prob = ro.Problem.simulate(RING)
    with pytest.raises(ro.InvalidProblem, match="x0 has shape"):
        ro.solve(prob, "sigma0", x0=np.zeros(6))
    with pytest.raises(ro.InvalidProblem, match="shape"):
        ro.agreement(prob, np.zeros(5), np.zeros(3))
    with pytest.raises(ro.InvalidProblem, match="NaN"):
        ro.Problem.simulate(RING, states=[0, 1, 2, np.nan, 4])


def test_an_unknown_solver_is_told_the_nearest_names():
    prob = ro.Problem.simulate(RING)
    with pytest.raises(ro.UnknownSolver, match=r"did you mean 'sigma-eta'.*relest-opt solvers"):
        ro.solve(prob, "sigma_eta")
    with pytest.raises(ro.UnknownSolver) as caught:
        ro.solve(prob, "gradient-magic")
    assert "did you mean" not in str(caught.value) and "relest-opt solvers" in str(caught.value)
    assert issubclass(ro.UnknownSolver, ro.InvalidProblem)
    assert issubclass(ro.InvalidProblem, ValueError)


def test_unknown_and_bad_options():
    prob = ro.Problem.simulate(RING)
    with pytest.raises(ro.InvalidOption, match=r"does not accept option.*tolerance"):
        ro.solve(prob, "sigma0", tolerance=1e-3)
    with pytest.raises(ro.InvalidOption, match="max_iter"):
        ro.solve(prob, "sigma0", max_iter=2.5)
    with pytest.raises(ro.InvalidOption, match="tol"):
        ro.solve(prob, "sigma-eta", tol=-1.0)


@pytest.mark.parametrize("eta", [1.0, 1.5, -0.1, float("nan"), "fast"])
def test_eta_outside_the_stable_range(eta):
    prob = ro.Problem.simulate(ro.graphs.ring(7))
    with pytest.raises(ro.InvalidOption, match="eta"):
        ro.solve(prob, "sigma-eta", eta=eta)


def test_eta_zero_on_a_bipartite_graph_is_refused():
    prob = ro.Problem.simulate(ro.graphs.ring(6))
    with pytest.raises(ro.InvalidOption, match="bipartite"):
        ro.solve(prob, "sigma-eta", eta=0.0)
    assert ro.solve(prob, "sigma-eta", eta=0.2).converged


def test_pinv_refuses_a_graph_too_large_for_memory(monkeypatch):
    from relest_opt.core import memory

    prob = ro.Problem.simulate(ro.graphs.ring(2000))
    monkeypatch.setattr(memory, "available_memory", lambda: 2**20)
    with pytest.raises(ro.InvalidProblem, match="sparse-direct"):
        ro.solve(prob, "pinv")


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["--graph", "grid:100000:100000", "--solver", "auto"], "structure alone needs"),
        (["--graph", "grid:20000:20000", "--solver", "pinv"], "structure alone needs"),
        (["--graph", "grid:3000:3000", "--solver", "pinv"], "'pinv' on 9000000 nodes needs"),
    ],
)
def test_sizes_that_do_not_fit_are_refused_before_anything_is_built(argv, said, capsys):
    """From the spec's numbers alone: no graph is built (the kernel killed the first two,
    and pinv refused the third after 7 minutes of building the problem)."""
    import relest_opt.graphs as graphs
    from relest_opt.cli import main

    def never(*args, **kwargs):
        raise AssertionError("the graph was built")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(graphs, "from_spec", never)
        assert main(["solve", *argv]) == 2
    err = capsys.readouterr().err
    assert said in err and "GiB" in err and len(err.splitlines()) == 1


def test_a_memory_error_is_one_line_naming_the_memory(capsys, monkeypatch):
    from relest_opt.cli import helpers, main

    def short(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(helpers, "simulated", short)
    assert main(["solve", "--graph", "ring:9", "--solver", "auto"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: out of memory") and "GiB" in err and len(err.splitlines()) == 1


def test_pinv_refuses_a_hundred_thousand_nodes_on_this_machine():
    prob = ro.Problem.simulate(ro.graphs.ring(10**5))
    with pytest.raises(ro.InvalidProblem, match="GiB"):
        ro.solve(prob, "pinv")


@pytest.mark.parametrize(
    "spec",
    [
        "",
        "nosuch:3",
        "ring",
        "ring:2",
        "ring:abc",
        "er:10:1.5",
        "circulant:10:6",
        "circulant:10:2",
        "regular:5:3",
        "cayley-dihedral:4:x",
    ],
)
def test_bad_graph_specs(spec):
    with pytest.raises(ro.InvalidProblem):
        ro.graphs.from_spec(spec)


def test_hopeless_erdos_renyi_is_refused_quickly():
    with pytest.raises(ro.InvalidProblem, match="almost never connected"):
        ro.graphs.erdos_renyi(10**5, 5e-5)


def test_data_float64_cannot_square_is_refused_naming_it():
    path = nx.path_graph(2)
    with pytest.raises(ro.InvalidProblem, match=r"weight 1e-200 .* outside \[1e-150"):
        ro.Problem.from_measurements(path, {(1, 0): 1.85}, weights={(1, 0): 1e-200})
    with pytest.raises(ro.InvalidProblem, match=r"\|value\| 1e\+200"):
        ro.Problem.from_measurements(path, {(1, 0): 1e200})
    with pytest.raises(ro.InvalidProblem, match="cannot hold the cost"):
        ro.Problem.from_measurements(path, {(1, 0): 1e120}, weights={(1, 0): 1e100})


@pytest.mark.parametrize("solver", ["cg", "osqp", "sigma-eta", "sparse-direct"])
def test_tiny_data_is_never_called_converged_with_a_wrong_answer(solver):
    prob = ro.Problem.from_measurements(nx.path_graph(3), {(0, 1): 1e-300, (1, 2): 2e-300})
    exact = np.array([-4e-300, -1e-300, 5e-300]) / 3  # x_1 - x_0 = 1e-300, x_2 - x_1 = 2e-300
    sol = ro.solve(prob, solver, **ro.get_solver(solver).tight_options)
    assert sol.residual > 0  # the check no longer underflows to 0
    if sol.converged:
        assert np.allclose(sol.x - sol.x.mean(), exact, rtol=1e-6, atol=0)


def test_a_tolerance_of_one_or_more_is_refused():
    prob = ro.Problem.simulate(RING)
    for solver in ("sigma-eta", "cg", "gossip", "osqp"):
        with pytest.raises(ro.InvalidOption, match=r"tol must be a number in \(0, 1\)"):
            ro.solve(prob, solver, tol=1e300)


def test_all_zero_measurements_give_zero_from_every_iterative_solver():
    prob = ro.Problem.from_measurements(
        nx.path_graph(4), dict.fromkeys([(0, 1), (1, 2), (2, 3)], 0.0)
    )
    for solver in ("lsqr", "cg", "amg-cg", "approx-chol-cg", "apxchol-pcg"):
        sol = ro.solve(prob, solver)
        assert sol.converged and not sol.x.any()


def test_a_missing_optional_package_gives_its_pip_command(tmp_path, capsys, monkeypatch):
    """report --html without plotly was "internal error (ModuleNotFoundError ...)"; it is one
    line naming the extra, before anything is written."""
    import sys

    from relest_opt.bench.store import ResultStore
    from relest_opt.cli import main

    store = tmp_path / "r.sqlite"
    ResultStore(store).close()
    monkeypatch.setitem(sys.modules, "plotly", None)  # as if not installed
    out = tmp_path / "report"
    assert main(["report", "--store", str(store), "--out", str(out), "--html"]) == 2
    err = capsys.readouterr().err
    assert "pip install -e '.[html]'" in err and len(err.splitlines()) == 1
    assert not out.exists()
