"""Pose graphs end to end (issue 33): orientations first, then positions, each a linear
least-squares problem built from the file's relative poses (:mod:`relest_opt.core.posefile`).

**Orientations in 2-D** (LAGO: Carlone, Aragues, Castellanos and Bona, "A fast and accurate
approximation for planar pose graph optimization", IJRR 2014): the headings are a scalar
relative-measurement problem once each measured heading difference has its multiple of
``2 pi`` fixed. Along a spanning tree the measurements are summed from the root; a chord
``i -> j`` (an edge off the tree) closes a cycle, and ``k = round((dtheta_ij + theta_i -
theta_j) / 2 pi)`` is the winding of that cycle: its measurement becomes ``dtheta_ij - 2 pi k``.
The tree is the odometric path (consecutive pose ids), as ``gtsam.lago``'s default, when it
spans the graph, and a breadth-first tree from the first pose otherwise. The weight of a
measurement is its heading's marginal information ``1 / Sigma_theta`` (``Sigma`` the inverse
of the edge's 3 x 3 information; GTSAM takes ``1 / sigma_theta^2`` of a diagonal model, the
same number, and refuses other models). The problem is solved and judged by the core
(:func:`relest_opt.solve`), its headings found up to one constant (the gauge), then shifted
so that the first pose's is 0.

**Rotations in 3-D** (the chordal relaxation: Carlone, Tron, Daniilidis and Dellaert,
"Initialization techniques for 3D SLAM: a survey on rotation estimation and its use in pose
graph optimization", ICRA 2015; ``gtsam.InitializePose3``'s default): ``R_j = R_i R_ij`` is
linear in the entries of the rotations, ``R_j^T = R_ij^T R_i^T`` column by column, so the
three columns of every ``R_i^T`` solve one sparse least-squares problem with three right-hand
sides and the first pose held at the identity; each ``3 x 3`` result is then projected onto
SO(3) by its SVD.

**GTSAM's anchor** (``gtsam/slam/InitializePose3.cpp``, ``buildLinearOrientationGraph``):
``gtsam.InitializePose3`` holds the relaxation not by ``X_0 = I`` but by a prior
``||X_a - I||_F^2`` of weight 1 on an extra anchor pose ``a``, tied to pose 0 by the graph's
own prior on it (made a between factor, weight ``1 / sigma`` for an isotropic ``sigma``);
eliminated, the two are one prior ``alpha ||X_0 - I||_F^2``, ``alpha = 1 / (1 + sigma)``.
The relaxation is invariant under ``X_i -> X_i G`` for every ``3 x 3`` ``G``, not only
rotations, so a soft anchor is no gauge: its minimum is ``X_i = Y_i (I + C / alpha)^-1``, ``Y``
the hard-anchored minimum and ``C = sum_k w_k E_k^T E_k`` the Gram matrix of its residuals
``E_k = Y_dst - R_k^T Y_src``. With the edges' weights far above 1 (``sqrt(100)`` on
``pose3example``) ``(I + C / alpha)^-1`` is far from a multiple of ``I`` and the projection
onto SO(3) keeps its skew: GTSAM's rotations are 2.5e-4 to 3.6e-3 from the chordal minimum
on the files it ships, at a (slightly) higher chordal cost. ``anchor_weight=1 / (1 + sigma)``
reproduces them to round-off; ``None`` (the default) is the chordal minimum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from relest_opt.core.errors import InvalidOption, InvalidProblem
from relest_opt.core.linalg import spd_lu
from relest_opt.core.posefile import PoseGraph, rotation_2d
from relest_opt.core.posefile import read as read_pose_graph
from relest_opt.core.problem import Problem
from relest_opt.core.solve import solve

ROTATION_WEIGHTS = ("gtsam", "information", "unit")
REFINES = (None, "lago", "gauss-newton")
HALVINGS = 20  # refine="gauss-newton": the step halved at most this many times
__all__ = [
    "Orientations",
    "PoseGraph",
    "Poses",
    "gauss_newton_step",
    "lago_step",
    "orientations",
    "pose_graph",
    "read_pose_graph",
]


@dataclass(frozen=True)
class Orientations:
    """The poses' orientations: ``rotation[i]`` (``(n, d, d)``), ``angle[i]`` in 2-D (the
    heading, not wrapped), the pose the gauge holds (``root``, identity), the spanning tree
    the windings came from (``tree``: ``"odometry"`` or ``"breadth-first"``), and, in 2-D,
    the core's Solution of the heading problem (status, residual, error bound) and the
    number of chords whose winding was not 0 (``wrapped``)."""

    rotation: np.ndarray
    angle: np.ndarray | None
    root: int
    tree: str
    solution: Any = None
    wrapped: int = 0
    info: dict[str, Any] = field(default_factory=dict)


def orientations(
    graph: PoseGraph | str | Path,
    *,
    solver: str = "sparse-direct",
    rotation_weight: str = "gtsam",
    anchor_weight: float | None = None,
    **options: Any,
) -> Orientations:
    """The orientations of ``graph`` (a :class:`PoseGraph` or a file): LAGO in 2-D, the
    chordal relaxation in 3-D (module docstring). ``solver`` and ``options`` solve the 2-D
    heading problem (any registered solver that takes known nodes). ``rotation_weight``
    (3-D): ``"gtsam"``, each edge weighted by the square root of its first rotation
    coordinate's information, as ``gtsam.InitializePose3`` does; ``"information"``, by the
    mean of the rotation block's diagonal (an inverse variance); ``"unit"``, all 1.
    ``anchor_weight`` (3-D): ``None`` holds pose 0's relaxed rotation at the identity (the
    chordal minimum); a positive number holds it by a prior of that weight instead, as
    ``gtsam.InitializePose3`` does (module docstring, "GTSAM's anchor": ``1 / (1 + sigma)``
    reproduces GTSAM's with a prior of sigma ``sigma`` on the first pose)."""
    if rotation_weight not in ROTATION_WEIGHTS:
        raise InvalidOption(
            f"rotation_weight must be one of {', '.join(ROTATION_WEIGHTS)}, got {rotation_weight!r}"
        )
    if not isinstance(graph, PoseGraph):
        graph = read_pose_graph(graph)
    _check_connected(graph)
    if graph.dim == 2:
        return _headings(graph, solver, options)
    if anchor_weight is not None and not (np.isfinite(anchor_weight) and anchor_weight > 0):
        raise InvalidOption(
            f"anchor_weight must be a positive finite number or None, got {anchor_weight!r}"
        )
    return _chordal(graph, rotation_weight, anchor_weight)


def _check_connected(graph: PoseGraph) -> None:
    parts, label = csgraph.connected_components(graph.adjacency, directed=False)
    if parts > 1:
        lonely = int(np.flatnonzero(label != label[0])[0])
        raise InvalidProblem(
            f"{graph.origin.get('file', 'the pose graph')}: the poses form {parts} separate "
            f"groups (pose {graph.nodes[lonely]} is not linked to pose {graph.nodes[0]}); "
            "relative measurements fix each group only up to its own frame"
        )


# ---------------------------------------------------------------------- 2-D: LAGO
def _tree(graph: PoseGraph) -> tuple[np.ndarray, str]:
    """``parent[i]`` of a spanning tree rooted at pose 0 (``parent[0] = -1``) and its kind."""
    n, labels = graph.n, np.asarray(graph.nodes)
    lo, hi = np.minimum(graph.src, graph.dst), np.maximum(graph.src, graph.dst)
    consecutive = (hi - lo == 1) & (labels[hi] - labels[lo] == 1)
    linked = np.zeros(n, dtype=bool)
    linked[hi[consecutive]] = True
    if linked[1:].all():  # every pose i > 0 is measured against pose i - 1: a path
        parent = np.arange(-1, n - 1)
        return parent, "odometry"
    _, predecessors = csgraph.breadth_first_order(graph.adjacency, 0, directed=False)
    parent = predecessors.astype(np.int64)
    parent[0] = -1
    return parent, "breadth-first"


def _tree_angles(n: int, parent: np.ndarray, child: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Headings summed from the root along the tree: ``theta[c] - theta[parent[c]] =
    delta`` for each tree child ``c`` (one equation each), ``theta[0] = 0``; solved as one
    sparse triangular-structured system (a tree has no fill)."""
    if np.array_equal(parent, np.arange(-1, n - 1)):  # the odometric path: a running sum
        theta = np.zeros(n)
        step = np.zeros(n)
        step[child] = delta
        theta[1:] = np.cumsum(step[1:])
        return theta
    rows = np.arange(child.size)
    others = parent[child]
    keep = others > 0
    B = sp.coo_array(
        (
            np.concatenate([np.ones(child.size), -np.ones(int(keep.sum()))]),
            (np.concatenate([rows, rows[keep]]), np.concatenate([child, others[keep]]) - 1),
        ),
        shape=(n - 1, n - 1),
    ).tocsc()
    theta = np.zeros(n)
    theta[1:] = spla.splu(B).solve(delta)
    return theta


def _headings(graph: PoseGraph, solver: str, options: dict[str, Any]) -> Orientations:
    n, src, dst, angle = graph.n, graph.src, graph.dst, graph.angle
    assert angle is not None
    parent, kind = _tree(graph)
    along = parent[dst] == src  # measured parent -> child
    against = parent[src] == dst  # measured child -> parent
    on_tree = along | against
    child_of = np.where(along, dst, src)
    signed = np.where(along, angle, -angle)
    first = np.full(n, -1)
    tree_edges = np.flatnonzero(on_tree)
    first[child_of[tree_edges[::-1]]] = tree_edges[::-1]  # the first measurement per child
    children = np.arange(1, n)
    theta_tree = _tree_angles(n, parent, children, signed[first[children]])
    winding = np.rint((angle + theta_tree[src] - theta_tree[dst]) / (2 * np.pi))
    winding[on_tree] = 0.0
    values = angle - 2 * np.pi * winding
    with np.errstate(all="ignore"):
        covariance = np.linalg.inv(graph.information)
    weights = 1.0 / covariance[:, 2, 2]
    bad = np.flatnonzero(~np.isfinite(weights) | ~(weights > 0))
    if bad.size:
        raise InvalidProblem(
            f"{graph.origin.get('file', 'the pose graph')}, line {graph.lines[bad[0]]}: the "
            "heading's variance is not positive and finite"
        )
    problem = Problem.from_arrays(
        src,
        dst,
        values,
        weights,
        nodes=graph.nodes,
        origin={**graph.origin, "stage": "headings (LAGO)"},
    )
    solution = solve(problem, solver, **options)
    heading = np.asarray(solution.x, dtype=float)
    heading = heading - heading[0]  # the gauge: pose 0's heading 0 (the optimum is unique up to it)
    return Orientations(
        rotation=rotation_2d(heading),
        angle=heading,
        root=0,
        tree=kind,
        solution=solution,
        wrapped=int(np.count_nonzero(winding)),
        info={"problem": problem},
    )


# ---------------------------------------------------------------------- 3-D: chordal
def _chordal(graph: PoseGraph, rotation_weight: str, anchor_weight: float | None) -> Orientations:
    """Rotations by the chordal relaxation (module docstring): minimise
    ``sum_k w_k ||X_dst - R_k^T X_src||_F^2`` over ``X_i = R_i^T`` with ``X_0 = I`` (or, with
    ``anchor_weight`` ``a``, plus ``a ||X_0 - I||_F^2``), then project each ``X_i^T`` onto
    SO(3)."""
    n, m = graph.n, graph.m
    src, dst = graph.src, graph.dst
    rotation_information = graph.rotation_information
    if rotation_weight == "gtsam":
        w = np.sqrt(rotation_information[:, 0, 0])
    elif rotation_weight == "information":
        w = np.trace(rotation_information, axis1=1, axis2=2) / 3.0
    else:
        w = np.ones(m)
    # the normal matrix, assembled by blocks (no 3m x 3n Jacobian): edge k adds w_k I at
    # (src, src) and (dst, dst), -w_k R_k at (src, dst) and -w_k R_k^T at (dst, src)
    a, b = np.divmod(np.arange(9), 3)  # entry (a, b) of a 3 x 3 block
    rows = np.concatenate([3 * src[:, None] + a, 3 * dst[:, None] + a]).ravel()
    cols = np.concatenate([3 * dst[:, None] + b, 3 * src[:, None] + b]).ravel()
    off = -w[:, None, None] * graph.rotation
    degree = np.bincount(src, w, n) + np.bincount(dst, w, n)
    if anchor_weight is not None:  # a prior ||X_0 - I||^2 of weight anchor_weight
        degree[0] += anchor_weight
    diagonal = np.arange(3 * n)
    normal = sp.coo_array(
        (
            np.concatenate([off.reshape(-1), off.transpose(0, 2, 1).reshape(-1),
                            np.repeat(degree, 3)]),
            (np.concatenate([rows, diagonal]), np.concatenate([cols, diagonal])),
        ),
        shape=(3 * n, 3 * n),
    ).tocsc()  # fmt: skip
    if anchor_weight is None:  # pose 0 held at X_0 = I: the chordal minimum
        X = np.empty((3 * n, 3))
        X[:3] = np.eye(3)
        X[3:] = spd_lu(normal[3:, 3:]).solve(-normal[3:, :3].toarray())
    else:  # the minimum X = Y (I + C / a)^-1 (module docstring)
        rhs = np.zeros((3 * n, 3))
        rhs[:3] = anchor_weight * np.eye(3)
        X = spd_lu(normal).solve(rhs)
    relaxed = X.reshape(n, 3, 3).transpose(0, 2, 1)  # R_i = X_i^T
    U, _, Vt = np.linalg.svd(relaxed)
    flip = np.linalg.det(U @ Vt) < 0
    U[flip, :, 2] *= -1
    rotation = U @ Vt
    return Orientations(rotation=rotation, angle=None, root=0, tree="none (chordal)")


# ---------------------------------------------------------------------- positions
@dataclass(frozen=True)
class Poses:
    """A pose graph's estimate: ``position[i]`` (``(n, d)``, pose 0 at the origin),
    ``rotation[i]`` (``(n, d, d)``), ``heading[i]`` in 2-D, the pose ids ``nodes``, the
    :class:`Orientations` of the first stage and the core's Solution of the positions
    (status, residual, error bound), and each stage's wall time in seconds (``seconds``:
    ``read``, ``orientations``, ``positions``, and ``refine`` with a refinement). With
    ``refine="lago"`` the poses are LAGO's second stage (:func:`lago_step`) and ``refined``
    holds its ``method`` and ``residual``; ``solution`` is still the judged positions stage it
    started from."""

    position: np.ndarray
    rotation: np.ndarray
    heading: np.ndarray | None
    nodes: list[int]
    orientations: Orientations
    solution: Any
    seconds: dict[str, float]
    graph: PoseGraph
    refined: dict[str, Any] | None = None

    @property
    def quaternion(self) -> np.ndarray:
        """``(n, 4)`` quaternions ``qx qy qz qw`` of 3-D rotations (``w >= 0``)."""
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(self.rotation).as_quat()
        return q * np.where(q[:, 3:] < 0, -1.0, 1.0)


def positions_problem(graph: PoseGraph, rotation: np.ndarray) -> Any:
    """The positions as a relative-measurement problem with full information: edge ``k``'s
    translation rotated into the world frame, ``R_src t_k``, with its translation information
    rotated likewise, ``R_src Omega_k R_src^T`` (the information of the translation given the
    rotations: the translation block of the edge's information); its solution is unique up to
    a translation (the gauge)."""

    R = rotation[graph.src]
    world = np.einsum("kab,kb->ka", R, graph.translation)
    information = R @ graph.translation_information @ R.transpose(0, 2, 1)
    information = 0.5 * (information + information.transpose(0, 2, 1))
    return Problem.from_arrays(
        graph.src,
        graph.dst,
        world,
        information,
        nodes=graph.nodes,
        origin={**graph.origin, "stage": "positions"},
    )


# ---------------------------------------------------------------------- LAGO's second stage
def lago_step(
    graph: PoseGraph, heading: np.ndarray, *, gtsam_sign: bool = False
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """LAGO's second stage (Carlone et al. 2014, section 4; ``computePoses`` of
    ``gtsam/slam/lago.cpp``): the full 2-D poses linearised once around the headings
    ``theta``, one sparse linear least-squares problem in every pose's ``(x, y, delta)``.
    Edge ``k`` (``i -> j``) measures, in the world frame, ``p_j - p_i = R(theta_i + delta_i)
    t_k ~ R(theta_i) t_k + delta_i R(theta_i) J t_k`` (``J`` the rotation by 90 degrees) and
    ``delta_j - delta_i = wrap(dtheta_k - theta_j + theta_i)``, with its ``3 x 3``
    information rotated into the world frame (``T_i Omega_k T_i^T``, ``T_i =
    diag(R(theta_i), 1)``: for GTSAM's diagonal models with equal x and y information the
    same weights as ``gtsam.lago``, which takes the local sigmas unrotated). The residual is
    linear in the positions, so this is also one Gauss-Newton step on that global-frame
    residual from any positions, ours included. Pose 0 is held at ``(0, 0, 0)`` (GTSAM holds
    it by a prior of variance 1e-6 in x, y and 1e-8 in the heading). Solved by a sparse LU of
    the normal equations (not a relative-measurement problem: the core does not judge it);
    returns the positions ``(n, 2)``, the headings ``theta + delta`` and ``residual``, the
    relative residual of the normal equations.

    ``gtsam_sign=True`` takes the heading rows' right-hand side as ``gtsam.lago``'s
    ``computePoses`` does, ``wrap(theta_j - theta_i - dtheta_k)``: the negative of the
    linearised residual. The two agree where the first stage's heading residuals are
    orthogonal to the second stage's cycles (``pose2example``, ``w100``, ``w10000``) and
    differ where they are not: on ``w20000`` up to 4.3 in position and pi in heading, and
    with GTSAM's sign ``lago_step`` is ``gtsam.lago``'s estimate to 3e-6 there
    (``tests/test_posegraph.py``); the residual's own sign (the default) has the lower
    nonlinear cost (``pose_cost`` 60,013 against 60,324 on ``w20000``)."""
    n, m = graph.n, graph.m
    src, dst = graph.src, graph.dst
    c, s = np.cos(heading[src]), np.sin(heading[src])
    tx, ty = graph.translation[:, 0], graph.translation[:, 1]
    world = np.stack([c * tx - s * ty, s * tx + c * ty], axis=1)  # R(theta_i) t_k
    lever = np.stack([-world[:, 1], world[:, 0]], axis=1)  # d/dtheta_i of R(theta_i) t_k
    turn = graph.angle - heading[dst] + heading[src]
    turn = np.angle(np.exp(1j * (-turn if gtsam_sign else turn)))  # wrapped, as Rot2.theta()
    # J (3m x 3n): rows 3k+a of edge k; columns 3i+a of pose i (x, y, delta)
    e = np.arange(m)
    rows = np.concatenate(
        [3 * e, 3 * e + 1, 3 * e, 3 * e + 1, 3 * e, 3 * e + 1, 3 * e + 2, 3 * e + 2]
    )
    cols = np.concatenate(
        [3 * dst, 3 * dst + 1, 3 * src, 3 * src + 1, 3 * src + 2, 3 * src + 2, 3 * dst + 2,
         3 * src + 2]
    )  # fmt: skip
    ones = np.ones(m)
    vals = np.concatenate([ones, ones, -ones, -ones, -lever[:, 0], -lever[:, 1], ones, -ones])
    J = sp.csr_array((vals, (rows, cols)), shape=(3 * m, 3 * n))
    b = np.column_stack([world, turn]).ravel()
    T = np.zeros((m, 3, 3))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1], T[:, 2, 2] = c, -s, s, c, 1.0
    W = T @ graph.information @ T.transpose(0, 2, 1)
    W = 0.5 * (W + W.transpose(0, 2, 1))
    block = np.arange(3 * m).reshape(m, 3)
    Wsp = sp.csr_array(
        (W.ravel(), (np.repeat(block, 3, axis=1).ravel(), np.tile(block, (1, 3)).ravel())),
        shape=(3 * m, 3 * m),
    )
    free = J[:, 3:]  # pose 0 held at (0, 0, 0)
    normal = (free.T @ Wsp @ free).tocsc()
    rhs = free.T @ (Wsp @ b)
    z = np.zeros(3 * n)
    z[3:] = spd_lu(normal).solve(rhs)
    scale = float(np.linalg.norm(rhs)) or 1.0
    residual = float(np.linalg.norm(normal @ z[3:] - rhs)) / scale
    z = z.reshape(n, 3)
    return z[:, :2], heading + z[:, 2], {"residual": residual}


# ---------------------------------------------------------------------- one Gauss-Newton step
def _skew(v: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` cross-product matrices ``[v]_x`` of the rows of ``v``."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _right_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """``J_r^-1(phi) = I + [phi]/2 + (1/t^2 - (1 + cos t) / (2 t sin t)) [phi]^2``, ``t =
    |phi|`` (its limit 1/12 near 0): ``Log(Exp(phi) Exp(d)) = phi + J_r^-1(phi) d + O(d^2)``."""
    t = np.linalg.norm(phi, axis=1)
    small = t < 1e-4
    safe = np.where(small, 1.0, t)
    coef = np.where(
        small, 1.0 / 12.0, 1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe))
    )
    K = _skew(phi)
    return np.eye(3) + 0.5 * K + coef[:, None, None] * (K @ K)


def pose_errors(
    graph: PoseGraph, position: np.ndarray, rotation: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge ``k``'s (``i -> j``) error at the poses, in the order of its information (the
    translation's, then the rotation's): ``R_k^T (R_i^T (p_j - p_i) - t_k)`` and the angle
    (3-D: the rotation vector) of ``R_k^T R_i^T R_j``, GTSAM's ``BetweenFactor`` error with
    the translation taken apart from the rotation (``Pose3.Logmap`` couples them by
    ``V(phi)^-1``, a second-order difference); with the pieces of its Jacobians,
    ``R_ij = R_i^T R_j`` and ``t_ij = R_i^T (p_j - p_i)``."""
    i, j = graph.src, graph.dst
    RiT = rotation[i].transpose(0, 2, 1)
    Rij = RiT @ rotation[j]
    tij = np.einsum("kab,kb->ka", RiT, position[j] - position[i])
    RmT = graph.rotation.transpose(0, 2, 1)
    e_t = np.einsum("kab,kb->ka", RmT, tij - graph.translation)
    E = RmT @ Rij
    if graph.dim == 2:
        e_r = np.arctan2(E[:, 1, 0], E[:, 0, 0])[:, None]
    else:
        from scipy.spatial.transform import Rotation

        e_r = Rotation.from_matrix(E).as_rotvec()
    return np.concatenate([e_t, e_r], axis=1), Rij, tij


def pose_cost(graph: PoseGraph, position: np.ndarray, rotation: np.ndarray) -> float:
    """The pose graph's cost ``1/2 sum_k e_k^T Omega_k e_k`` at the poses (:func:`pose_errors`;
    GTSAM's ``graph.error`` to second order in the errors)."""
    e = pose_errors(graph, position, rotation)[0]
    return 0.5 * float(np.einsum("ka,kab,kb->", e, graph.information, e))


def gauss_newton_step(
    graph: PoseGraph, position: np.ndarray, rotation: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """One Gauss-Newton step on the pose graph's nonlinear cost (:func:`pose_cost`) from the
    poses, every pose's ``(p, R)`` moved by ``(p + R dp, R Exp(dtheta))`` (GTSAM's Pose3 and
    Pose2 charts), pose 0 held: the normal equations of the errors linearised at the poses,
    edge ``k`` (``i -> j``) with ``d e_t = R_k^T (-dp_i + [t_ij]_x dtheta_i + R_ij dp_j)``
    (2-D: ``-J t_ij dtheta_i``, ``J`` the rotation by 90 degrees) and ``d e_r = J_r^-1(e_r)
    (dtheta_j - R_ij^T dtheta_i)`` (2-D: ``dtheta_j - dtheta_i``), weighted by its full
    information. ``gtsam.InitializePose3.initialize`` ends with this step from the chordal
    rotations and zero translations (``computePoses``); from the pipeline's positions it
    starts nearer. Solved by a sparse LU of the normal equations (a nonlinear step: the core
    does not judge it). Far from the optimum the full step can raise the cost (``w20000``:
    21,151 to 413,664): it is then halved until the cost does not rise (at most
    ``HALVINGS`` times; else the poses are kept). Returns the positions, the rotations and
    ``cost_before``, ``cost_after`` (:func:`pose_cost`), ``residual`` (the normal
    equations' relative residual) and ``halvings`` (-1: the poses kept)."""
    d, n, m = graph.dim, graph.n, graph.m
    D = 3 if d == 2 else 6  # a pose's tangent: (dp, dtheta)
    e, Rij, tij = pose_errors(graph, position, rotation)
    RmT = graph.rotation.transpose(0, 2, 1)
    Ai, Aj = np.zeros((m, D, D)), np.zeros((m, D, D))
    Ai[:, :d, :d], Aj[:, :d, :d] = -RmT, RmT @ Rij
    if d == 2:
        lever = np.stack([-tij[:, 1], tij[:, 0]], axis=1)  # J t_ij
        Ai[:, :2, 2] = -np.einsum("kab,kb->ka", RmT, lever)
        Ai[:, 2, 2], Aj[:, 2, 2] = -1.0, 1.0
    else:
        Jinv = _right_jacobian_inverse(e[:, 3:])
        Ai[:, :3, 3:] = RmT @ _skew(tij)
        Ai[:, 3:, 3:] = -Jinv @ Rij.transpose(0, 2, 1)
        Aj[:, 3:, 3:] = Jinv
    W = graph.information
    WAi, WAj = W @ Ai, W @ Aj
    blocks = [
        (graph.src, graph.src, Ai.transpose(0, 2, 1) @ WAi),
        (graph.src, graph.dst, Ai.transpose(0, 2, 1) @ WAj),
        (graph.dst, graph.src, Aj.transpose(0, 2, 1) @ WAi),
        (graph.dst, graph.dst, Aj.transpose(0, 2, 1) @ WAj),
    ]
    a = np.arange(D)
    rows = np.concatenate([(D * u[:, None, None] + a[None, :, None]).repeat(D, 2).ravel()
                           for u, _, _ in blocks])  # fmt: skip
    cols = np.concatenate([(D * v[:, None, None] + a[None, None, :]).repeat(D, 1).ravel()
                           for _, v, _ in blocks])  # fmt: skip
    vals = np.concatenate([block.ravel() for _, _, block in blocks])
    H = sp.csc_array((vals, (rows, cols)), shape=(D * n, D * n))
    g = np.zeros(D * n)
    for u, A in ((graph.src, WAi), (graph.dst, WAj)):
        g += np.bincount(
            (D * u[:, None] + a).ravel(), np.einsum("kab,ka->kb", A, e).ravel(), minlength=D * n
        )
    H = H[D:, :][:, D:].tocsc()  # pose 0 held
    rhs = -g[D:]
    step = np.zeros(D * n)
    step[D:] = _block_solve(graph, H, rhs, D)
    scale = float(np.linalg.norm(rhs)) or 1.0
    residual = float(np.linalg.norm(H @ step[D:] - rhs)) / scale
    step = step.reshape(n, D)
    before = 0.5 * float(np.einsum("ka,kab,kb->", e, W, e))  # pose_cost at the poses
    for halvings in range(HALVINGS + 1):  # the step, halved while the cost would rise
        scaled = step / 2.0**halvings
        moved, turned = _retract(position, rotation, scaled)
        after = pose_cost(graph, moved, turned)
        if after <= before:
            break
    else:  # no step along this direction lowers the cost: the poses are kept
        moved, turned, after, halvings = position, rotation, before, -1
    return moved, turned, {"cost_before": before, "cost_after": after, "residual": residual,
                           "halvings": halvings}  # fmt: skip


def _retract(
    position: np.ndarray, rotation: np.ndarray, step: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The poses moved by ``step`` (by pose: ``dp`` then ``dtheta``) in their own frames."""
    d = position.shape[1]
    moved = position + np.einsum("kab,kb->ka", rotation, step[:, :d])
    if d == 2:
        return moved, rotation @ rotation_2d(step[:, 2])
    from scipy.spatial.transform import Rotation

    return moved, rotation @ Rotation.from_rotvec(step[:, 3:]).as_matrix()


def _block_solve(graph: PoseGraph, H: sp.csc_array, rhs: np.ndarray, D: int) -> np.ndarray:
    """``H z = rhs`` for the normal equations of poses 1..n-1 (``D`` unknowns each) by a
    sparse LU in a minimum-degree order of the poses' graph, each pose's block kept
    together (SuperLU's own order on the scalar matrix fills up to 5% more and takes 1.2-1.4x
    the time on GTSAM's sphere, Manhattan and city files)."""
    pattern = (graph.adjacency + graph.adjacency.T).astype(bool).astype(float)
    degree = np.asarray(pattern.sum(axis=1)).ravel() + 1.0
    poses = (sp.diags_array(degree) - pattern).tocsc()[1:, :][:, 1:]  # SPD, for its order
    order = np.argsort(spd_lu(poses).perm_c)
    big = (D * order[:, None] + np.arange(D)).ravel()
    lu = spla.splu(
        sp.csc_matrix(H[big, :][:, big]),
        permc_spec="NATURAL",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
    z = np.empty_like(rhs)
    z[big] = lu.solve(rhs[big])
    return z


def pose_graph(
    graph: PoseGraph | str | Path,
    *,
    solver: str = "sparse-direct",
    rotation_weight: str = "gtsam",
    anchor_weight: float | None = None,
    refine: str | None = None,
    format: str | None = None,
    order: str | None = None,
) -> Poses:
    """Estimate every pose of a pose graph (a :class:`PoseGraph` or a file): orientations
    (LAGO in 2-D, chordal in 3-D), then positions with each measurement's full information
    rotated into the world frame (:func:`positions_problem`), both solved by ``solver`` and
    judged by the core. Pose 0 (the smallest id) is the origin with the identity rotation.
    ``refine="lago"`` (2-D) then takes LAGO's second stage (:func:`lago_step`: the headings
    corrected jointly with the positions, as ``gtsam.lago.initialize``);
    ``refine="gauss-newton"`` (2-D and 3-D) one Gauss-Newton step on the nonlinear cost from
    the pipeline's poses (:func:`gauss_newton_step`, as ``gtsam.InitializePose3``'s last
    step); ``None`` keeps the linear stages' estimate. ``rotation_weight`` and
    ``anchor_weight``: :func:`orientations`."""
    if refine not in REFINES:
        raise InvalidOption(
            f"refine must be one of {', '.join(map(repr, REFINES))}, got {refine!r}"
        )
    started = time.perf_counter()
    if not isinstance(graph, PoseGraph):
        graph = read_pose_graph(graph, format=format, order=order)
    if refine == "lago" and graph.dim != 2:
        raise InvalidOption(
            f"refine='lago' is LAGO's second stage, for 2-D pose graphs; "
            f"{graph.origin.get('file', 'this graph')} is 3-D: leave refine at None"
        )
    read_at = time.perf_counter()
    found = orientations(
        graph, solver=solver, rotation_weight=rotation_weight, anchor_weight=anchor_weight
    )
    oriented_at = time.perf_counter()
    solution = solve(positions_problem(graph, found.rotation), solver)
    position = np.asarray(solution.x, dtype=float).reshape(graph.n, graph.dim)
    position = position - position[0]  # the gauge: pose 0 at the origin
    done_at = time.perf_counter()
    seconds = {
        "read": read_at - started,
        "orientations": oriented_at - read_at,
        "positions": done_at - oriented_at,
    }
    rotation, heading, refined = found.rotation, found.angle, None
    if refine == "lago":
        assert heading is not None
        position, heading, refined = lago_step(graph, heading)
        refined["method"] = "lago"
        rotation = rotation_2d(heading)
        seconds["refine"] = time.perf_counter() - done_at
    elif refine == "gauss-newton":
        position, rotation, refined = gauss_newton_step(graph, position, rotation)
        refined["method"] = "gauss-newton"
        if heading is not None:
            heading = heading + np.angle(
                np.exp(1j * (np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0]) - heading))
            )
        seconds["refine"] = time.perf_counter() - done_at
    return Poses(
        position=position,
        rotation=rotation,
        heading=heading,
        nodes=graph.nodes,
        orientations=found,
        solution=solution,
        seconds=seconds,
        graph=graph,
        refined=refined,
    )
