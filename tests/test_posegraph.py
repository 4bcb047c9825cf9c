"""Pose graphs end to end (issue 33): the reader against GTSAM's, LAGO headings and chordal
rotations against closed forms, a dense least-squares solve and GTSAM's initialisers."""

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from relest_opt import posegraph
from relest_opt.core import posefile
from relest_opt.core.errors import InvalidProblem


def _data() -> Path:
    gtsam = pytest.importorskip("gtsam", reason="the gtsam extra is not installed")
    return Path(gtsam.__file__).parent / "Data"


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _loop_2d(n: int, turns: int, rng: np.random.Generator, noise: float = 0.0):
    """A closed loop of ``n`` poses winding ``turns`` times, plus chords across it, as g2o
    lines: headings reach ``2 pi turns``, so the chords' measured differences wrap."""
    theta = 2 * np.pi * turns * np.arange(n) / n
    position = np.stack([np.cos(theta / turns), np.sin(theta / turns)], 1) * 10
    edges = [(i, (i + 1) % n) for i in range(n)] + [(i, (i + n // 3) % n) for i in range(0, n, 5)]
    lines = []
    for i, j in edges:
        c, s = np.cos(theta[i]), np.sin(theta[i])
        local = np.array([[c, s], [-s, c]]) @ (position[j] - position[i])
        dtheta = np.angle(np.exp(1j * (theta[j] - theta[i]))) + noise * rng.standard_normal()
        lines.append(f"EDGE_SE2 {i} {j} {local[0]:.17g} {local[1]:.17g} {dtheta:.17g} "
                     "100 0 0 100 0 400")  # fmt: skip
    return "\n".join(lines) + "\n", theta


@pytest.mark.parametrize("tree", ["odometry", "breadth-first"])
def test_lago_headings_unwrap_every_cycle_of_a_noise_free_graph(tmp_path, tree):
    text, theta = _loop_2d(40, turns=3, rng=np.random.default_rng(0))
    if tree == "breadth-first":  # no odometry 4 -> 5: the path of ids does not span
        text = "".join(line for line in text.splitlines(True) if " 4 5 " not in line)
    graph = posefile.read(_write(tmp_path, "loop.g2o", text))
    found = posegraph.orientations(graph)
    assert found.solution.status == "converged" and found.wrapped > 0
    wrapped = np.angle(np.exp(1j * (found.angle - theta)))
    assert np.max(np.abs(wrapped)) < 1e-9  # every heading, up to its multiple of 2 pi
    assert found.tree == tree


def test_chordal_rotations_match_a_dense_solve_and_the_truth_without_noise(tmp_path):
    rng = np.random.default_rng(1)
    n = 12
    truth = Rotation.random(n, random_state=rng).as_matrix()
    truth = truth[0].T @ truth  # pose 0 at the identity, as the gauge holds it
    edges = [(i, i + 1) for i in range(n - 1)] + [(0, 6), (3, 9), (11, 2), (5, 10)]
    lines = []
    for i, j in edges:
        x, y, z, w = Rotation.from_matrix(truth[i].T @ truth[j]).as_quat()
        upper = " ".join(["1 0 0 0 0 0", "1 0 0 0 0", "1 0 0 0", "1 0 0", "1 0", "1"])
        lines.append(f"EDGE_SE3:QUAT {i} {j} 1 0 0 {x:.17g} {y:.17g} {z:.17g} "
                     f"{w:.17g} {upper}")  # fmt: skip
    graph = posefile.read(_write(tmp_path, "rotations.g2o", "\n".join(lines) + "\n"))
    found = posegraph.orientations(graph)
    assert np.max(np.abs(found.rotation - truth)) < 1e-12
    # with noise: the relaxation is the dense least-squares solution, projected
    noisy = (
        graph.rotation
        @ Rotation.from_rotvec(0.05 * rng.standard_normal((len(edges), 3))).as_matrix()
    )
    graph = dataclasses.replace(graph, rotation=noisy)
    rows = []
    for k, (i, j) in enumerate(edges):
        row = np.zeros((3, 3 * n))
        row[:, 3 * j : 3 * j + 3] = np.eye(3)
        row[:, 3 * i : 3 * i + 3] = -noisy[k].T
        rows.append(row)
    A = np.vstack(rows)
    X = np.vstack([np.eye(3), np.linalg.lstsq(A[:, 3:], -A[:, :3], rcond=None)[0]])
    U, _, Vt = np.linalg.svd(X.reshape(n, 3, 3).transpose(0, 2, 1))
    found = posegraph.orientations(graph, rotation_weight="unit")
    assert np.max(np.abs(found.rotation - U @ Vt)) < 1e-12


@pytest.mark.parametrize("name", ["pose2example.txt", "w100_30.g2o", "cityTrees_reduced_1k.g2o"])
def test_reader_and_lago_headings_equal_gtsam(name):
    import gtsam

    path = _data() / name
    graph = posefile.read(path)
    factors, _ = gtsam.readG2o(str(path), False)
    poses = [factors.at(k).measured() for k in range(factors.size())]
    measured = np.array([[*pose.translation(), pose.theta()] for pose in poses])
    assert np.array_equal(measured[:, :2], graph.translation)
    assert np.allclose(measured[:, 2], graph.angle, rtol=0, atol=1e-15)  # GTSAM: cos and sin
    for k in (0, factors.size() - 1):
        R = factors.at(k).noiseModel().R()
        assert np.allclose(R.T @ R, graph.information[k], rtol=1e-9)
    tight = gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-8))
    factors.add(gtsam.PriorFactorPose2(graph.nodes[0], gtsam.Pose2(), tight))
    theirs = gtsam.lago.initializeOrientations(factors)
    found = posegraph.orientations(graph)
    lago = np.array([theirs.at(key)[0] for key in graph.nodes])
    assert found.solution.status == "converged"
    assert np.max(np.abs(found.angle - lago)) < 1e-6


@pytest.mark.parametrize("name", ["pose3example.txt", "pose3example-grid.txt"])
def test_reader_3d_equals_gtsam_and_chordal_is_initialize_pose3s_with_its_anchor(name):
    import gtsam

    path = _data() / name
    graph = posefile.read(path)
    factors, _ = gtsam.readG2o(str(path), True)
    for k in range(factors.size()):
        pose = factors.at(k).measured()
        assert np.allclose(pose.translation(), graph.translation[k], atol=1e-15)
        assert np.allclose(pose.rotation().matrix(), graph.rotation[k], atol=1e-15)
    sigma = 1e-3  # the prior the report's runs put on the first pose
    factors.add(gtsam.PriorFactorPose3(graph.nodes[0], gtsam.Pose3(),
                                       gtsam.noiseModel.Isotropic.Sigma(6, sigma)))  # fmt: skip
    theirs = gtsam.InitializePose3.initializeOrientations(factors)
    chordal = np.array([theirs.atRot3(key).matrix() for key in graph.nodes])
    anchored = posegraph.orientations(graph, anchor_weight=1 / (1 + sigma))
    assert np.max(np.abs(anchored.rotation - chordal)) < 1e-9
    # held hard at pose 0, the chordal minimum: not GTSAM's, at a lower chordal cost
    found = posegraph.orientations(graph)
    assert np.max(np.abs(found.rotation - chordal)) > 1e-4

    def cost(R):
        w = np.sqrt(graph.rotation_information[:, 0, 0])
        gap = R[graph.dst] - R[graph.src] @ graph.rotation
        return float(np.sum(w * np.sum(gap**2, axis=(1, 2))))

    assert cost(found.rotation) < cost(chordal)


def test_every_shipped_pose_graph_reads_with_its_information_convention():
    data = _data()
    city = posefile.read(data / "T1_city10000_04.txt")
    assert city.origin["format"] == "city10000" and city.n == 10000
    assert city.origin["skipped"] == {"alternative hypotheses": 200}
    assert np.array_equal(city.information[0], np.diag([900.0, 900.0, 10000.0]))
    sphere = posefile.read(data / "sphere_smallnoise.graph")
    assert sphere.dim == 3 and "identity" in sphere.origin["information"]
    toro = posefile.read(data / "w100.graph")  # TORO order: I_xx I_xy I_yy I_tt I_xt I_yt
    assert toro.origin["order"] == "toro" and np.array_equal(toro.information[0], np.eye(3))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE2 1 2 1 0 0 1 0 1 1 0 0\n", "one format"),
        ("EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE3:QUAT 1 2 " + "0 " * 6 + "1" + " 1" * 21
         + "\n", "3-D line in a 2-D"),
        ("EDGE2 0 1 1 0 0 1 0 0 1 0 1\n", "order='g2o'"),
        ("EDGE_SE2 0 1 1 0 0 1 0 0 1 0 -1\n", "not positive definite"),
        ("EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 0" + " 1" * 21 + "\n", "quaternion has norm 0"),
        ("EDGE2 0 1 1 0 2 1 0 0\n", "says 2 hypotheses but holds 1"),
        ("VERTEX_SE2 5 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n", "has a VERTEX line but no edge"),
        # issue 30: city10000's fixed fields and alternatives were not read, so any text passed
        ("EDGE2 0 1_000 1 0 1 1.0 0 0\n", "EDGE2 '1_000' is not a number"),
        ("EDGE2 0 1 1 0 1 1 0 0\nEDGE2 1 1 2 0 2 1 0 0 5 x 5\n", "line 2: EDGE2 'x' is not a"),
        # issue 30: a huge information was refused without its file and line
        ("EDGE_SE2 0 1 1 0 0 1e200 0 0 1e200 0 1e200\n", "outside [1e-150, 1e+150]"),
        ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1e308\nEDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1"
         + "".join(" 1" + " 0" * k for k in range(5, -1, -1)) + "\n",
         "line 1: the quaternion has norm inf"),  # issue 30: it came after a RuntimeWarning
        ("EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1" + "".join(" 1e-200" + " 0" * k for k in range(5, -1, -1))
         + "\n", "eigenvalues 1e-200..1e-200"),
    ],
)  # fmt: skip
def test_files_read_as_another_problem_are_refused_with_their_line(tmp_path, text, message):
    suffix = ".graph" if text.startswith("EDGE2 0 1 1 0 0 1 0 0") else ".g2o"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the refusal alone: no numpy warning before it
        with pytest.raises(InvalidProblem, match="line") as caught:
            posefile.read(_write(tmp_path, "bad" + suffix, text))
    assert message in str(caught.value)


def test_two_separate_groups_of_poses_are_refused(tmp_path):
    text = "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 2 3 1 0 0 1 0 0 1 0 1\n"
    with pytest.raises(InvalidProblem, match="2 separate groups"):
        posegraph.orientations(_write(tmp_path, "two.g2o", text))


def _dense_positions(graph, rotation):
    """The positions' block least squares, dense: rows ``p_dst - p_src = R_src t_k`` whitened
    by the Cholesky factor of ``R_src Omega_k R_src^T``, pose 0 held at the origin."""
    d, n = graph.dim, graph.n
    rows, rhs = [], []
    for k in range(graph.m):
        R = rotation[graph.src[k]]
        info = R @ graph.translation_information[k] @ R.T
        W = np.linalg.cholesky(info).T
        A = np.zeros((d, d * n))
        A[:, d * graph.dst[k] : d * graph.dst[k] + d] = np.eye(d)
        A[:, d * graph.src[k] : d * graph.src[k] + d] -= np.eye(d)
        rows.append(W @ A)
        rhs.append(W @ (R @ graph.translation[k]))
    A, b = np.vstack(rows)[:, d:], np.concatenate(rhs)
    return np.vstack([np.zeros(d), np.linalg.lstsq(A, b, rcond=None)[0].reshape(n - 1, d)])


@pytest.mark.parametrize("dim", [2, 3])
def test_positions_equal_a_dense_solve_with_the_full_rotated_information(tmp_path, dim):
    rng = np.random.default_rng(dim)
    n, lines = 9, []
    edges = [(i, i + 1) for i in range(n - 1)] + [(0, 4), (2, 7), (8, 3)]
    for i, j in edges:
        t = rng.normal(size=dim)
        L = np.tril(rng.normal(size=(3 * dim - 3, 3 * dim - 3))) + 3 * np.eye(3 * dim - 3)
        info = L @ L.T  # a full, non-isotropic information over translation and rotation
        upper = " ".join(f"{v:.17g}" for v in info[np.triu_indices(3 * dim - 3)])
        if dim == 2:
            lines.append(f"EDGE_SE2 {i} {j} {t[0]:.17g} {t[1]:.17g} {rng.normal():.17g} {upper}")
        else:
            q = Rotation.from_rotvec(rng.normal(size=3)).as_quat()
            pose = " ".join(f"{v:.17g}" for v in (*t, *q))
            lines.append(f"EDGE_SE3:QUAT {i} {j} {pose} {upper}")
    graph = posefile.read(_write(tmp_path, "full.g2o", "\n".join(lines) + "\n"))
    poses = posegraph.pose_graph(graph)
    assert poses.solution.status == "converged"
    expected = _dense_positions(graph, poses.rotation)
    assert np.max(np.abs(poses.position - expected)) < 1e-9 * np.abs(expected).max()


def _gtsam_lago(graph):
    """GTSAM's factors of ``graph`` with a tight prior on pose 0, ``gtsam.lago.initialize``'s
    Values, and its poses as ``(n, 3)`` rows ``x, y, theta``."""
    import gtsam

    from relest_opt.bench.measures.posegraph import _factor_graph

    factors = _factor_graph(gtsam, graph)
    tight = gtsam.noiseModel.Isotropic.Sigma(3, 1e-8)
    factors.add(gtsam.PriorFactorPose2(graph.nodes[0], gtsam.Pose2(), tight))
    theirs = gtsam.lago.initialize(factors)
    lago = np.array([[theirs.atPose2(k).x(), theirs.atPose2(k).y(), theirs.atPose2(k).theta()]
                     for k in graph.nodes])  # fmt: skip
    return factors, theirs, lago


@pytest.mark.parametrize("name", ["pose2example.txt", "w100_30.g2o"])
def test_refine_lago_equals_gtsam_lago_and_its_lm_iterations(name):
    import gtsam

    from relest_opt.bench.measures.posegraph import _values

    graph = posefile.read(_data() / name)
    factors, theirs, lago = _gtsam_lago(graph)
    poses = posegraph.pose_graph(graph, refine="lago")
    assert poses.refined["residual"] < 1e-12
    assert np.max(np.abs(poses.position - lago[:, :2])) < 1e-6
    assert np.max(np.abs(np.angle(np.exp(1j * (poses.heading - lago[:, 2]))))) < 1e-6
    plain = posegraph.pose_graph(graph)  # the headings held: not LAGO's poses
    assert np.max(np.abs(plain.position - lago[:, :2])) > 1e-3
    iterations = []
    for start in (_values(gtsam, graph.nodes, poses.position, poses.rotation, False), theirs):
        optimizer = gtsam.LevenbergMarquardtOptimizer(factors, start)
        optimizer.optimize()
        iterations.append(optimizer.iterations())
    assert iterations[0] == iterations[1]


def _consistent_graph(tmp_path, dim, rng, n=10):
    """Noise-free measurements of random poses (pose 0 at the identity) with full,
    non-isotropic informations, and the poses."""
    if dim == 2:
        heading = np.r_[0.0, rng.uniform(-3, 3, n - 1)]
        rotation = posefile.rotation_2d(heading)
    else:
        rotation = Rotation.random(n, random_state=rng).as_matrix()
        rotation = rotation[0].T @ rotation
    position = np.vstack([np.zeros(dim), rng.normal(size=(n - 1, dim)) * 3])
    edges = [(i, i + 1) for i in range(n - 1)] + [(0, 5), (2, 8), (9, 3), (4, 7)]
    D, lines = 3 * dim - 3, []
    for i, j in edges:
        t = rotation[i].T @ (position[j] - position[i])
        L = np.tril(rng.normal(size=(D, D))) + 3 * np.eye(D)
        upper = " ".join(f"{v:.17g}" for v in (L @ L.T)[np.triu_indices(D)])
        if dim == 2:
            turn = np.angle(np.exp(1j * (heading[j] - heading[i])))
            lines.append(f"EDGE_SE2 {i} {j} {t[0]:.17g} {t[1]:.17g} {turn:.17g} {upper}")
        else:
            q = Rotation.from_matrix(rotation[i].T @ rotation[j]).as_quat()
            pose = " ".join(f"{v:.17g}" for v in (*t, *q))
            lines.append(f"EDGE_SE3:QUAT {i} {j} {pose} {upper}")
    graph = posefile.read(_write(tmp_path, f"consistent{dim}.g2o", "\n".join(lines) + "\n"))
    return graph, position, rotation


@pytest.mark.parametrize("dim", [2, 3])
def test_a_gauss_newton_step_converges_quadratically_to_consistent_poses(tmp_path, dim):
    """With exact measurements the poses are the cost's zero; Gauss-Newton from poses moved
    off them by ``h`` lands within ``O(h^2)``, which only the right Jacobians give (a wrong
    term leaves an ``O(h)`` error)."""
    rng = np.random.default_rng(10 + dim)
    graph, position, rotation = _consistent_graph(tmp_path, dim, rng)
    assert posegraph.pose_cost(graph, position, rotation) < 1e-20
    for h in (1e-2, 1e-3):
        moved = position + h * rng.normal(size=position.shape)
        moved[0] = 0
        if dim == 2:
            turned = rotation @ posefile.rotation_2d(np.r_[0, h * rng.normal(size=graph.n - 1)])
        else:
            spin = np.vstack([np.zeros(3), h * rng.normal(size=(graph.n - 1, 3))])
            turned = rotation @ Rotation.from_rotvec(spin).as_matrix()
        p, R, info = posegraph.gauss_newton_step(graph, moved, turned)
        assert info["residual"] < 1e-12 and info["cost_after"] < info["cost_before"]
        assert np.max(np.abs(p - position)) < 30 * h**2
        assert np.max(np.abs(R - rotation)) < 30 * h**2
        p2, R2, _ = posegraph.gauss_newton_step(graph, p, R)  # and again: O(h^4)
        assert max(np.max(np.abs(p2 - position)), np.max(np.abs(R2 - rotation))) < max(
            1e3 * h**4, 1e-12
        )


@pytest.mark.parametrize(
    "name", ["pose2example.txt", "w100_30.g2o", "pose3example-grid.txt", "sphere2500.txt"]
)
def test_refine_gauss_newton_lowers_gtsams_cost_and_lms_iterations_below_gtsams_start(name):
    """``refine="gauss-newton"``: the cost is GTSAM's ``graph.error`` (to second order in
    the errors), one step lowers it, and LM from there needs no more iterations than from
    GTSAM's own initialiser (``lago.initialize``, ``InitializePose3.initialize``)."""
    import gtsam

    from relest_opt.bench.measures.posegraph import _factor_graph, _values

    graph = posefile.read(_data() / name)
    three = graph.dim == 3
    factors = _factor_graph(gtsam, graph)
    anchored = gtsam.NonlinearFactorGraph(factors)
    Pose, Prior = (
        (gtsam.Pose3, gtsam.PriorFactorPose3) if three else (gtsam.Pose2, gtsam.PriorFactorPose2)
    )
    anchored.add(
        Prior(graph.nodes[0], Pose(), gtsam.noiseModel.Isotropic.Sigma(6 if three else 3, 1e-3))
    )
    plain = posegraph.pose_graph(graph)
    poses = posegraph.pose_graph(graph, refine="gauss-newton")
    assert poses.refined["method"] == "gauss-newton" and poses.refined["residual"] < 1e-10
    before = factors.error(_values(gtsam, graph.nodes, plain.position, plain.rotation, three))
    ours = _values(gtsam, graph.nodes, poses.position, poses.rotation, three)
    assert abs(poses.refined["cost_before"] - before) < 1e-3 * before
    assert factors.error(ours) < before
    theirs = (gtsam.InitializePose3.initialize if three else gtsam.lago.initialize)(anchored)
    iterations = []
    for start in (ours, theirs):
        optimizer = gtsam.LevenbergMarquardtOptimizer(anchored, start)
        optimizer.optimize()
        iterations.append(optimizer.iterations())
    assert iterations[0] <= iterations[1], iterations


def test_lago_step_with_gtsams_heading_sign_is_gtsam_lago_on_w20000():
    """Where refine='lago' and gtsam.lago part (w20000: 4.3 in position), the cause is the
    sign of the heading rows' right-hand side in GTSAM's computePoses: with its sign the step
    is gtsam.lago's estimate; with the residual's own sign the nonlinear cost is lower."""
    graph = posefile.read(_data() / "w20000.txt")
    *_, lago = _gtsam_lago(graph)
    heading = posegraph.orientations(graph).angle
    costs = []
    for sign in (True, False):
        position, turned, _ = posegraph.lago_step(graph, heading, gtsam_sign=sign)
        apart = np.max(np.linalg.norm(position - lago[:, :2], axis=1))
        assert (apart < 1e-5) if sign else (apart > 1.0), apart
        costs.append(posegraph.pose_cost(graph, position, posefile.rotation_2d(turned)))
    assert costs[1] < costs[0]
    # far from the optimum a full Gauss-Newton step raises the cost (21,151 to 413,664): halved
    poses = posegraph.pose_graph(graph, refine="gauss-newton")
    assert poses.refined["halvings"] > 0
    assert poses.refined["cost_after"] < poses.refined["cost_before"]


def test_refine_and_anchor_weight_are_refused_where_they_do_not_apply(tmp_path):
    from relest_opt.core.errors import InvalidOption

    path = _write(tmp_path, "r.g2o", "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1" + " 1 0 0 0 0 0"
                  " 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1\n")  # fmt: skip
    with pytest.raises(InvalidOption, match="2-D pose graphs"):
        posegraph.pose_graph(path, refine="lago")
    with pytest.raises(InvalidOption, match="refine must be one of"):
        posegraph.pose_graph(path, refine="levenberg-marquardt")
    with pytest.raises(InvalidOption, match="anchor_weight must be"):
        posegraph.orientations(path, anchor_weight=0.0)


def test_solve_writes_every_pose_of_a_pose_graph_file(tmp_path, capsys):
    from relest_opt.cli.app import main

    text, theta = _loop_2d(30, turns=1, rng=np.random.default_rng(5))
    path = _write(tmp_path, "loop.g2o", text)
    out = tmp_path / "poses.csv"
    assert main(["solve", "--measurements", str(path), "--solver", "sparse-direct",
                 "--output", str(out)]) == 0  # fmt: skip
    assert "orientations  converged" in capsys.readouterr().out
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert out.read_text().startswith("node,x,y,heading\n") and table.shape == (30, 4)
    expected = np.stack([np.cos(theta), np.sin(theta)], 1) * 10  # the loop, pose 0 at origin
    expected = expected - expected[0]
    assert np.max(np.abs(table[:, 1:3] - expected)) < 1e-9  # noise-free: the truth exactly
    # the distributed sigma-eta takes the coupled positions too (d x d block degrees)
    sigma = tmp_path / "sigma.csv"
    assert main(["solve", "--measurements", str(path), "--solver", "sigma-eta",
                 "--output", str(sigma)]) == 0  # fmt: skip
    assert np.max(np.abs(np.loadtxt(sigma, delimiter=",", skiprows=1) - table)) < 1e-6
    capsys.readouterr()
    # a solver that cannot take coupled states: one line naming those that can, exit 2
    assert main(["solve", "--measurements", str(path), "--solver", "min-norm-consensus"]) == 2
    assert "sparse-direct" in capsys.readouterr().err


def test_solve_refines_a_pose_graph_by_a_gauss_newton_step_and_refuses_it_elsewhere(
    tmp_path, capsys
):
    from relest_opt.cli.app import main

    text, _ = _loop_2d(30, turns=1, rng=np.random.default_rng(5), noise=0.05)
    path, out = _write(tmp_path, "loop.g2o", text), tmp_path / "poses.csv"
    assert main(["solve", "--measurements", str(path), "--solver", "sparse-direct",
                 "--refine", "gauss-newton", "--output", str(out)]) == 0  # fmt: skip
    assert "refine (gauss-newton)  not judged (nonlinear)" in capsys.readouterr().out
    expected = posegraph.pose_graph(path, refine="gauss-newton")
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.array_equal(table[:, 1:3], expected.position)
    assert expected.refined["cost_after"] < expected.refined["cost_before"]
    assert main(["solve", "--graph", "grid:4:4", "--solver", "auto", "--refine", "lago"]) == 2
    assert "this problem is scalar" in capsys.readouterr().err


def test_the_pose_graph_measurement_and_its_report(tmp_path):
    pytest.importorskip("gtsam", reason="the gtsam extra is not installed")
    from relest_opt.bench.measures import Drawn
    from relest_opt.bench.measures.posegraph import pose_graph
    from relest_opt.core.record import Record
    from relest_opt.reports import pose_graphs

    infos = []
    for name in ("pose2example", "pose3example-grid"):
        info = pose_graph(Drawn(f"dataset:{name}", 0, {}), None, {"timing_repeats": 1}, None).info
        assert info["positions_status"] == "converged"
        # LM from either start reaches the same optimum; ours starts at a finite cost above it
        assert info["ours"]["final_cost"] == pytest.approx(info["gtsam"]["final_cost"], rel=1e-6)
        assert info["ours"]["initial_cost"] >= info["ours"]["final_cost"] * (1 - 1e-9)
        assert info["ours"]["position_max"] < 0.2  # the files' poses are about 1 apart
        if info["dim"] == 2:  # LAGO's second stage: gtsam.lago's estimate, its LM iterations
            assert info["lago_vs_gtsam"]["position_max"] < 1e-5
            assert info["lago"]["lm_iterations"] == info["gtsam"]["lm_iterations"]
        else:  # the chordal rotations with GTSAM's anchor are InitializePose3's
            assert info["rotation_vs_gtsam"]["gtsam_anchor"] < 1e-9
            assert info["rotation_vs_gtsam"]["chordal_minimum"] > 1e-4
        # one Gauss-Newton step: a lower cost, LM no longer than from GTSAM's estimate
        assert info["gn_step"]["cost_after"] < info["gn_step"]["cost_before"]
        assert info["gn"]["lm_iterations"] <= info["gtsam"]["lm_iterations"]
        infos.append({**info, "measure": "pose-graph"})
    records = [Record(solver="", status="measured", info=info) for info in infos]
    written = pose_graphs.write(tmp_path, records, "relest-opt pose-graphs")
    readme = written[0].read_text()
    assert "| pose2example | 2 | 11 | 12 |" in readme and "| pose3example-grid | 3 | 27 |" in readme
    assert "## relest-opt with GTSAM's choices" in readme and "## One Gauss-Newton step" in readme
    assert "LM takes no more iterations than from GTSAM's initialiser on 2 of 2" in readme
    assert (tmp_path / "results.csv").read_text().count("\n") == 3


def test_the_table_of_gtsams_files_in_the_docs_is_what_happens():
    data = _data()
    docs = Path(__file__).parents[1] / "docs" / "your-data.md"
    rows = [line for line in docs.read_text().splitlines() if line.startswith("| `")]
    assert len(rows) >= 30
    for row in rows:
        name, outcome = (cell.strip() for cell in row.strip("|").split("|")[:2])
        path = data / name.strip("`")
        if outcome.startswith("refused"):
            with pytest.raises(InvalidProblem):
                posefile.read(path)
            continue
        graph = posefile.read(path)
        dim, poses, edges = outcome.removeprefix("read: ").split(", ")[:3]
        assert (f"{graph.dim}-D", f"{graph.n} poses") == (dim, poses), name
        assert edges.split(" (")[0] == f"{graph.m} edges", name
