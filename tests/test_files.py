"""The user's own data: index arrays, CSV files and 2-D pose graphs (g2o, TORO)."""

import csv
import json

import networkx as nx
import numpy as np
import pytest

import relest_opt as ro
from relest_opt.cli import main


def _lstsq(n, src, dst, values, weights):
    """The weighted least-squares estimate, minimum norm, straight from numpy."""
    C = np.zeros((len(src), n))
    C[np.arange(len(src)), src] = 1.0
    C[np.arange(len(src)), dst] = -1.0
    root = np.sqrt(weights)
    x = np.linalg.lstsq(root[:, None] * C, -root * np.asarray(values), rcond=None)[0]
    return x - x.mean()


def test_from_arrays_matches_from_measurements_and_lstsq():
    rng = np.random.default_rng(0)
    graph = ro.graphs.erdos_renyi(30, 0.2, seed=4)
    pairs = [(u, v) for u, v in graph.edges] + [(v, u) for u, v in list(graph.edges)[::2]]
    src, dst = np.array(pairs).T
    values, weights = rng.normal(size=len(pairs)), rng.uniform(0.1, 10, len(pairs))
    a = ro.Problem.from_arrays(src, dst, values, weights)
    b = ro.Problem.from_measurements(
        graph, dict(zip(pairs, values, strict=True)), dict(zip(pairs, weights, strict=True))
    )
    assert abs(a.normal.L - b.normal.L).max() == 0 and np.array_equal(a.normal.xt, b.normal.xt)
    x = ro.solve(a, "sparse-direct").x
    assert np.allclose(x, _lstsq(30, src, dst, values, weights), atol=1e-10)


def test_from_arrays_takes_repeated_measurements_and_labels():
    prob = ro.Problem.from_arrays(
        [0, 0, 1, 2], [1, 1, 2, 0], [1.0, 1.2, 1.0, -2.0], nodes=["a", "b", "c"]
    )
    assert prob.nodes == ("a", "b", "c") and prob.m == 3 and prob.n_measurements == 4
    x = ro.solve(prob, "pinv").x
    assert np.allclose(x, _lstsq(3, [0, 0, 1, 2], [1, 1, 2, 0], [1.0, 1.2, 1.0, -2.0], np.ones(4)))


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        (([0, 1], [1], [1.0, 2.0]), "differ in length"),
        (([0, 1], [1, 0], [1.0, np.nan]), "must be finite"),
        (([0, 1], [1, 1], [1.0, 2.0]), "with itself"),
        (([0, 2], [1, 3], [1.0, 2.0]), "disconnected"),
        (([0.5], [1], [1.0]), "integer node indices"),
    ],
)
def test_from_arrays_refuses_bad_arrays(arrays, message):
    with pytest.raises(ro.InvalidProblem, match=message):
        ro.Problem.from_arrays(*arrays)
    with pytest.raises(ro.InvalidProblem, match="must be > 0"):
        ro.Problem.from_arrays([0], [1], [1.0], [0.0])


def _write(path, text):
    path.write_text(text)
    return path


def test_a_csv_with_string_labels_and_one_way_edges(tmp_path):
    path = _write(
        tmp_path / "m.csv",
        "i,j,value,weight\nalice,bob,1.0,2\nbob,carol,0.5,1\ncarol,alice,-1.4,1\ncarol,dave,2,1\n",
    )
    prob = ro.Problem.read(path)
    assert prob.nodes == ("alice", "bob", "carol", "dave") and prob.m == 4
    x = ro.solve(prob, "auto").x
    expected = _lstsq(4, [0, 1, 2, 2], [1, 2, 0, 3], [1.0, 0.5, -1.4, 2.0], np.array([2, 1, 1, 1]))
    assert np.allclose(x, expected, atol=1e-10)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "is empty"),
        ("i,j\n0,1\n", "line 1: .* lacks column.*value"),
        ("i,j,value\n0,1,1.0\n1,2,abc\n", "line 3: value 'abc' is not a number"),
        ("i,j,value\n0,1,1.0\n1,2\n", "line 3: 2 fields"),
        ("i,j,value,weight\n0,1,1.0,-2\n", "line 2: weight -2.0 must be > 0"),
        ("i,j,value\n0,0,1.0\n", "line 2: node '0' measured against itself"),
        ("i,j,value\n", "no measurements"),
        ("i,j,value\n0,1,1\n2,3,1\n", "disconnected"),
    ],
)
def test_bad_csv_files_are_refused_naming_the_line(tmp_path, text, message):
    with pytest.raises(ro.InvalidProblem, match=message):
        ro.Problem.read(_write(tmp_path / "bad.csv", text))


POSES = [(0, 0.0, 0.0, 0.0), (1, 1.0, 0.0, np.pi / 2), (2, 1.0, 1.0, np.pi), (3, 0.0, 1.0, 0.3)]


def _pose_graph(path, vertex, edge, info):
    lines = [f"{vertex} {i} {x} {y} {t}" for i, x, y, t in POSES]
    truth = {i: (x, y) for i, x, y, _ in POSES}
    for i, j in ((0, 1), (1, 2), (2, 3), (3, 0), (0, 2)):
        theta = POSES[i][3]
        world = np.subtract(truth[j], truth[i])
        local = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]]) @ world
        lines.append(f"{edge} {i} {j} {local[0]} {local[1]} 0 {info}")
    lines.append("FIX 0")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(
    ("name", "vertex", "edge", "info"),
    [
        ("g.g2o", "VERTEX_SE2", "EDGE_SE2", "4 1 0 9 0 1"),  # I11 I12 I13 I22 I23 I33
        ("t.graph", "VERTEX2", "EDGE2", "4 1 9 1 0 0"),  # Ixx Ixy Iyy Itt Ixt Iyt
    ],
)
def test_pose_graphs_give_world_frame_translations(tmp_path, name, vertex, edge, info):
    path = _pose_graph(tmp_path / name, vertex, edge, info)
    for c, coordinate in enumerate("xy"):
        prob = ro.Problem.read(path, coordinate=coordinate)
        truth = np.array([p[1 + c] for p in POSES])
        x = ro.solve(prob, "sparse-direct").x
        assert np.allclose(x, truth - truth.mean(), atol=1e-12)  # noiseless: exact
    assert prob.origin["skipped"] == {"FIX": 1} and prob.origin["frame"] == "world"
    local = ro.Problem.read(path, frame="local")
    assert not np.allclose(ro.solve(local, "sparse-direct").x, x)


def test_pose_graph_weights_are_the_world_coordinates_inverse_variances(tmp_path):
    path = _pose_graph(tmp_path / "g.g2o", "VERTEX_SE2", "EDGE_SE2", "4 1 0 9 0 1")
    prob = ro.Problem.read(path, coordinate="x")
    info = np.array([[4.0, 1.0], [1.0, 9.0]])
    for k, i in enumerate(prob.src):
        theta = POSES[int(prob.nodes[i])][3]
        R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        assert prob.weights[k] == pytest.approx(1.0 / (R @ np.linalg.inv(info) @ R.T)[0, 0])


def test_bad_pose_graphs_name_the_line(tmp_path):
    path = _write(tmp_path / "g.g2o", "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n")
    with pytest.raises(ro.InvalidProblem, match=r"line 1: pose 0 has no VERTEX"):
        ro.Problem.read(_write(tmp_path / "h.g2o", "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n"))
    assert ro.Problem.read(path).n == 2
    with pytest.raises(ro.InvalidProblem, match="line 2: EDGE_SE2 needs 11 numbers"):
        ro.Problem.read(_write(tmp_path / "s.g2o", "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0\n"))
    with pytest.raises(ro.InvalidProblem, match=r"line 1: .*not positive definite"):
        ro.Problem.read(
            _write(tmp_path / "p.g2o", "EDGE_SE2 0 1 1 0 0 0 0 0 1 0 1\n"), frame="local"
        )


def test_the_command_line_solves_a_file_and_writes_the_estimate(tmp_path, capsys):
    path = _write(tmp_path / "m.csv", "i,j,value\nb,a,1\na,c,2\nc,b,-3.1\n")
    out = tmp_path / "est.csv"
    argv = ["solve", "--measurements", str(path), "--solver", "auto", "--output", str(out)]
    assert main([*argv, "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["status"] == "converged" and record["graph"] == str(path)
    with out.open() as handle:
        rows = list(csv.DictReader(handle))
    x = ro.solve(ro.Problem.read(path), "pinv").x
    assert [r["node"] for r in rows] == ["a", "b", "c"]
    assert np.allclose([float(r["estimate"]) for r in rows], x, atol=1e-12)
    bad = _write(tmp_path / "bad.csv", "i,j,value\na,b,1\nb,c,oops\n")
    assert (
        main(["solve", "--measurements", str(bad), "--solver", "auto", "--output", str(out)]) == 2
    )
    assert "line 3" in capsys.readouterr().err
    assert main(["compare", "--measurements", str(path), "--solver", "cg", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["comparisons"][0]["rows"][0]["agree"]


def test_a_networkx_free_path_at_scale_keeps_the_graph_right():
    index = ro.graphs.index_from_spec("grid:30:40")
    sim = ro.Problem.simulate(index, seed=3)
    rebuilt = ro.Problem.from_arrays(sim.src, sim.dst, sim.values)
    edges = {
        tuple(sorted(e)) for e in zip(index.edge_u.tolist(), index.edge_v.tolist(), strict=True)
    }
    got = {
        tuple(sorted(e))
        for e in zip(
            rebuilt.structure.edge_u.tolist(), rebuilt.structure.edge_v.tolist(), strict=True
        )
    }
    assert edges == got and nx.is_connected(nx.Graph(list(got)))
