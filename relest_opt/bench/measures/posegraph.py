"""A pose graph end to end beside GTSAM's initialisers (``reports/pose-graphs/``): the
pipeline of :mod:`relest_opt.posegraph` and ``gtsam.lago`` (2-D) or
``gtsam.InitializePose3`` (3-D), timed in one process, then GTSAM's Levenberg-Marquardt on
Pose2/Pose3 started from each: the nonlinear cost at each initialiser's estimate, the
iterations LM takes from it, and each estimate's distance from LM's optimum. The pipeline
with one Gauss-Newton step on the full poses (``refine="gauss-newton"``) is another start,
and in 2-D the pipeline with LAGO's second stage (``refine="lago"``); in 3-D the chordal
rotations are compared with GTSAM's, as the minimum and with GTSAM's anchor
(``anchor_weight``).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from relest_opt.bench.measures.base import Measurement, Reference
from relest_opt.core import options as opt
from relest_opt.core.errors import InvalidProblem
from relest_opt.core.posefile import rotation_2d

POSE_GRAPH = opt.Schema(
    "pose graph end to end",
    {
        "timing_repeats": opt.Count(3, "timed runs of each initialiser, the median kept", low=1),
        "max_lm_iterations": opt.Count(100, "Levenberg-Marquardt's iteration limit", low=1),
    },
)
PRIOR_SIGMA = 1e-3  # GTSAM's gauge: a prior on the first pose at the identity


def pose_graph(
    problem: Any, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """The data set of the run's spec (``dataset:NAME``, a pose graph of
    :data:`relest_opt.datasets.POSE_GRAPHS`) through both pipelines and LM (module
    docstring). The run builds no problem (``Measure.problem = False``): ``problem`` is the
    :class:`~relest_opt.bench.measures.Drawn` spec."""
    import gtsam

    from relest_opt import datasets, posegraph
    from relest_opt.datasets import DATASET_PREFIX

    settings = POSE_GRAPH.merge(options)
    spec = str(problem.spec)
    if not spec.startswith(DATASET_PREFIX):
        raise InvalidProblem(f"pose-graph measures a data set (dataset:NAME), not {spec!r}")
    name = spec[len(DATASET_PREFIX) :].partition(":")[0]
    path = str(datasets.pose_graph_file(name))
    repeats = int(settings["timing_repeats"])

    ours_s, read_s = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        graph = datasets.pose_graph(name)
        read_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        poses = posegraph.pose_graph(graph)
        ours_s.append(time.perf_counter() - start)
    three = graph.dim == 3
    start = time.perf_counter()
    try:
        _gtsam_read(gtsam, path, three, graph.origin.get("order"))
        gtsam_read_s: float | None = time.perf_counter() - start
        read_note = None
    except RuntimeError as exc:  # GTSAM's reader refuses the file
        gtsam_read_s, read_note = None, "GTSAM's reader refuses the file: " + _line(exc)
    info: dict[str, Any] = {
        "dataset": name,
        "file": path.rsplit("/", 1)[-1],
        "dim": graph.dim,
        "n": graph.n,
        "edges": graph.m,
        "information": graph.origin["information"],
        "skipped": graph.origin["skipped"],
        "ours_read_s": statistics.median(read_s),
        "ours_s": statistics.median(ours_s),
        "ours_stages_s": poses.seconds,
        "orientations_status": str(getattr(poses.orientations.solution, "status", "")),
        "positions_status": str(poses.solution.status),
        "positions_error_bound": _bound(poses.solution),
        "wrapped": poses.orientations.wrapped,
        "tree": poses.orientations.tree,
        "gtsam_read_s": gtsam_read_s,
        "gtsam_read_note": read_note,
        "prior_sigma": PRIOR_SIGMA,
    }
    factors = _factor_graph(gtsam, graph)  # both sides on one reading of the file: ours
    keys = graph.nodes
    Pose, Prior = (
        (gtsam.Pose3, gtsam.PriorFactorPose3) if three else (gtsam.Pose2, gtsam.PriorFactorPose2)
    )
    tight = gtsam.noiseModel.Isotropic.Sigma(6 if three else 3, PRIOR_SIGMA)
    anchored = gtsam.NonlinearFactorGraph(factors)
    anchored.add(Prior(keys[0], Pose(), tight))
    initialise = gtsam.InitializePose3.initialize if three else gtsam.lago.initialize
    called = "gtsam.InitializePose3.initialize" if three else "gtsam.lago.initialize"
    theirs_s = []
    for _ in range(repeats):
        start = time.perf_counter()
        try:
            theirs = initialise(anchored)
        except (RuntimeError, IndexError) as exc:  # GTSAM's own failure (indeterminate, map::at)
            info["gtsam_note"] = f"{called} fails: {type(exc).__name__}: {_line(exc)}"
            return Measurement(None, info)
        theirs_s.append(time.perf_counter() - start)
    ours = _values(gtsam, keys, poses.position, poses.rotation, three)
    info["gtsam_s"] = statistics.median(theirs_s)
    starts = [("ours", ours), ("gtsam", theirs)]
    if three:  # the chordal rotations against GTSAM's: the minimum, and with GTSAM's anchor
        rotations = gtsam.InitializePose3.initializeOrientations(anchored)
        chordal = np.array([rotations.atRot3(key).matrix() for key in keys])
        held = posegraph.orientations(graph, anchor_weight=1 / (1 + PRIOR_SIGMA))
        info["rotation_vs_gtsam"] = {
            "chordal_minimum": float(np.max(np.abs(poses.rotation - chordal))),
            "gtsam_anchor": float(np.max(np.abs(held.rotation - chordal))),
        }
    else:  # LAGO's second stage too (refine="lago"), timed as the pipeline
        lago_s = []
        for _ in range(repeats):
            start = time.perf_counter()
            refined = posegraph.pose_graph(graph, refine="lago")
            lago_s.append(time.perf_counter() - start)
        info["lago_s"] = statistics.median(lago_s)
        lago = _values(gtsam, keys, refined.position, refined.rotation, three)
        starts.append(("lago", lago))
    stepped_s = []  # one Gauss-Newton step on the full poses, timed as the pipeline
    for _ in range(repeats):
        start = time.perf_counter()
        stepped = posegraph.pose_graph(graph, refine="gauss-newton")
        stepped_s.append(time.perf_counter() - start)
    info["gn_s"] = statistics.median(stepped_s)
    kept = ("cost_before", "cost_after", "residual", "halvings")
    info["gn_step"] = {k: stepped.refined[k] for k in kept}
    starts.append(("gn", _values(gtsam, keys, stepped.position, stepped.rotation, three)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(settings["max_lm_iterations"]))
    runs = {}
    for label, start_values in starts:
        optimizer = gtsam.LevenbergMarquardtOptimizer(anchored, start_values, params)
        begin = time.perf_counter()
        result = optimizer.optimize()
        runs[label] = {
            "initial_cost": float(factors.error(start_values)),
            "lm_iterations": int(optimizer.iterations()),
            "lm_s": time.perf_counter() - begin,
            "final_cost": float(factors.error(result)),
            "result": result,
        }
    best = min(runs, key=lambda label: runs[label]["final_cost"])
    optimum = runs[best]["result"]
    for label, start_values in starts:
        run = runs[label]
        run.pop("result")
        run.update(_distance(gtsam, keys, start_values, optimum, three))
        info[label] = run
    info["optimum_from"] = best
    info["ours_vs_gtsam"] = _distance(gtsam, keys, ours, theirs, three)
    if not three:
        info["lago_vs_gtsam"] = _distance(gtsam, keys, lago, theirs, three)
    return Measurement(None, info)


def _gtsam_read(gtsam: Any, path: str, three: bool, order: str | None) -> Any:
    """GTSAM's own reading of the file, timed beside ours: ``load2D`` in TORO's matrix order
    where relest-opt reads TORO order (``readG2o`` takes g2o's order only), ``readG2o``
    otherwise."""
    if order == "toro" and not three:
        return gtsam.load2D(path, noiseFormat=gtsam.NoiseFormat.NoiseFormatTORO)[0]
    return gtsam.readG2o(path, three)[0]


def _factor_graph(gtsam: Any, graph: Any) -> Any:
    """The pose graph as GTSAM between factors with each edge's full information (3-D:
    permuted from the file's translation-first order to Pose3's rotation-first tangent)."""
    factors = gtsam.NonlinearFactorGraph()
    d = graph.dim
    order = np.r_[d : graph.information.shape[1], 0:d] if d == 3 else np.arange(3)
    for k in range(graph.m):
        i, j = graph.nodes[graph.src[k]], graph.nodes[graph.dst[k]]
        noise = gtsam.noiseModel.Gaussian.Information(graph.information[k][np.ix_(order, order)])
        if d == 3:
            pose = gtsam.Pose3(gtsam.Rot3(graph.rotation[k]), graph.translation[k])
            factors.add(gtsam.BetweenFactorPose3(i, j, pose, noise))
        else:
            t = graph.translation[k]
            factors.add(
                gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(t[0], t[1], graph.angle[k]), noise)
            )
    return factors


def _line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200]


def _bound(solution: Any) -> float | None:
    bound = getattr(solution, "error_bound", None)
    value = getattr(bound, "value", bound)
    return None if value is None else float(value)


def _values(gtsam: Any, keys: list[int], position: np.ndarray, rotation: np.ndarray, three: bool):
    values = gtsam.Values()
    for i, key in enumerate(keys):
        if three:
            values.insert(key, gtsam.Pose3(gtsam.Rot3(rotation[i]), position[i]))
        else:
            heading = float(np.arctan2(rotation[i, 1, 0], rotation[i, 0, 0]))
            values.insert(key, gtsam.Pose2(position[i, 0], position[i, 1], heading))
    return values


def _arrays(gtsam: Any, keys: list[int], values: Any, three: bool):
    if three:
        poses = [values.atPose3(key) for key in keys]
        return (
            np.array([p.translation() for p in poses]),
            np.array([p.rotation().matrix() for p in poses]),
        )
    poses = [values.atPose2(key) for key in keys]
    position = np.array([[p.x(), p.y()] for p in poses])
    return position, rotation_2d(np.array([p.theta() for p in poses]))


def _distance(gtsam: Any, keys: list[int], a: Any, b: Any, three: bool) -> dict[str, float]:
    """Largest and RMS position distance and largest rotation angle (radians) between two
    estimates in the same frame (pose 0 held at the identity by both)."""
    pa, ra = _arrays(gtsam, keys, a, three)
    pb, rb = _arrays(gtsam, keys, b, three)
    distance = np.linalg.norm(pa - pb, axis=1)
    relative = ra.transpose(0, 2, 1) @ rb
    cos = np.clip((np.trace(relative, axis1=1, axis2=2) - (1 if three else 0)) / 2, -1, 1)
    return {
        "position_max": float(distance.max()),
        "position_rms": float(np.sqrt(np.mean(distance**2))),
        "rotation_max": float(np.arccos(cos).max()),
    }
