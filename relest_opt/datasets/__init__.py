"""Real data sets that ship inside installed packages: loaded by name, never downloaded.

>>> from relest_opt import datasets
>>> "w10000" in datasets.names()
True

Each :class:`Dataset` says where its data come from (package, file, licence). Loading one
whose package is missing raises :class:`DatasetUnavailable` with the ``pip install`` that
brings it; :func:`available` says which load here.

- **Pose graphs** (GTSAM's ``Data/`` folder, TORO format): ``w100`` and ``w10000`` (the
  Manhattan-world simulations of Olson et al. shipped with TORO and GTSAM). One translation
  coordinate becomes the problem (``coordinate="x"`` or ``"y"``), expressed in the world frame
  by the file's own pose estimates (:mod:`relest_opt.core.files`); the file's
  ``EQUIV`` lines are skipped and counted in ``problem.origin["skipped"]``.
- **Pose graphs read whole** (GTSAM's ``Data/``, 2-D and 3-D: ``w20000``, ``city10000``,
  ``city-trees-1k``, ``victoria-park-1k``, ``pose2example``, ``sphere2500``,
  ``sphere-smallnoise``, ``pose3example-grid``): :func:`pose_graph` gives the file's
  :class:`~relest_opt.core.posefile.PoseGraph` (every pose graph here, ``w100`` and
  ``w10000`` too) for :func:`relest_opt.pose_graph`; :func:`load` gives their positions
  problem (orientations estimated first, then the translations with their full information:
  :func:`relest_opt.posegraph.positions_problem`).
- **Geometric graphs with true positions** (pygsp's shipped ``.mat`` files): ``minnesota``
  (the Minnesota road network, 2642 nodes) and ``david-sensor-net`` (a 500-node sensor
  network). The true coordinate of each node is the state (``coordinate="xy"``: both, a
  vector problem); each edge is measured in both
  directions with Gaussian noise of standard deviation 1% of the graph's median edge length
  (``noise_fraction``), seeded.
"""

from __future__ import annotations

import importlib.util
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from relest_opt.core.errors import InvalidProblem, RelestError
from relest_opt.core.graph import GraphIndex
from relest_opt.core.noise import Gaussian
from relest_opt.core.problem import Problem

if TYPE_CHECKING:
    from relest_opt.core.posefile import PoseGraph

NOISE_FRACTION = 0.01
DATASET_PREFIX = "dataset:"  # a sweep's graph spec that names a data set: dataset:NAME[:k=v]


class DatasetUnavailable(RelestError):
    """A data set whose package is not installed here."""


@dataclass(frozen=True)
class Dataset:
    """One loadable data set and where it comes from."""

    name: str
    description: str
    package: str
    file: str
    licence: str
    install: str
    loader: Callable[..., Problem]

    def unavailable_reason(self) -> str | None:
        if importlib.util.find_spec(self.package) is None:
            return f"needs the {self.package} package: {self.install}"
        return None


def _gtsam_file(name: str) -> Path:
    import gtsam

    return Path(gtsam.findExampleDataFile(name))


def _pose_graph(file: str) -> Callable[..., Problem]:
    def load(*, coordinate: str = "x", seed: int | None = None) -> Problem:
        problem = Problem.read(_gtsam_file(file), format="toro", coordinate=coordinate)
        problem.origin.update(dataset=file.rsplit(".", 1)[0], package="gtsam")
        return problem

    return load


def _positions(file: str) -> Callable[..., Problem]:
    """The positions problem of a pose graph: orientations estimated first (LAGO in 2-D,
    chordal in 3-D), then each translation rotated into the world frame with its full
    information (:func:`relest_opt.posegraph.positions_problem`)."""

    def load(*, seed: int | None = None, coordinate: str | None = None) -> Problem:
        from relest_opt import posegraph

        if coordinate is not None:
            raise InvalidProblem(
                f"{file} is read whole (every pose, orientations then positions): it has no "
                "coordinate option; w100 and w10000 take one"
            )

        graph = posegraph.read_pose_graph(_gtsam_file(file))
        found = posegraph.orientations(graph)
        problem = posegraph.positions_problem(graph, found.rotation)
        problem.origin.update(dataset=file.rsplit(".", 1)[0], package="gtsam")
        return problem

    return load


def _pygsp_graph(make: str, **arguments: object) -> Callable[..., Problem]:
    def load(
        *, coordinate: str = "x", seed: int | None = 0, noise_fraction: float = NOISE_FRACTION
    ) -> Problem:
        from pygsp import graphs

        with warnings.catch_warnings():  # pygsp 0.6 calls scipy APIs that now warn
            warnings.simplefilter("ignore")
            graph = getattr(graphs, make)(**arguments)
        if coordinate not in ("x", "y", "xy"):
            raise InvalidProblem(f"coordinate must be 'x', 'y' or 'xy', got {coordinate!r}")
        upper = sp.triu(sp.csr_array(graph.W), k=1, format="coo")
        u, v = upper.row.astype(np.int64), upper.col.astype(np.int64)
        coords = np.asarray(graph.coords, dtype=float)
        length = float(np.median(np.hypot(*(coords[u] - coords[v]).T)))
        index = GraphIndex.from_edges(graph.N, u, v)
        sigma = noise_fraction * length
        states = coords if coordinate == "xy" else coords[:, "xy".index(coordinate)]
        problem = Problem.simulate(index, seed=seed, noise=Gaussian(sigma), states=states)
        problem.origin.update(
            dataset=make, package="pygsp", coordinate=coordinate, noise_sigma=sigma
        )
        return problem

    return load


GTSAM_INSTALL = "pip install 'relest-opt[datasets]'"
WHOLE_POSE_GRAPHS = {  # name: (file in GTSAM's Data/, description), loaded as positions
    "w20000": ("w20000.txt", "Manhattan-world pose graph, 20,061 poses, 26,831 edges"),
    "city10000": ("T1_city10000_04.txt", "City10000, 10,000 poses, 20,687 edges"),
    "city-trees-1k": ("cityTrees_reduced_1k.g2o", "CityTrees, 1,000 poses (landmarks skipped)"),
    "victoria-park-1k": (
        "victoriaPark_reduced_1k.g2o",
        "Victoria Park, 1,000 poses (landmarks skipped)",
    ),
    "pose2example": ("pose2example.txt", "a small 2-D pose graph, 11 poses"),
    "sphere2500": ("sphere2500.txt", "3-D sphere, 2,500 poses, 4,949 edges"),
    "sphere-smallnoise": (
        "sphere_smallnoise.graph",
        "3-D sphere, 2,200 poses, 8,647 edges (no information in the file: identity)",
    ),
    "pose3example-grid": ("pose3example-grid.txt", "a small 3-D grid of 27 poses"),
}
PYGSP_INSTALL = "pip install 'relest-opt[datasets]'"
DATASETS: dict[str, Dataset] = {
    "w100": Dataset(
        "w100",
        "Manhattan-world pose graph, 100 poses (TORO format)",
        "gtsam",
        "gtsam/Data/w100.graph",
        "BSD (GTSAM)",
        GTSAM_INSTALL,
        _pose_graph("w100.graph"),
    ),
    "w10000": Dataset(
        "w10000",
        "Manhattan-world pose graph, 10,000 poses, 64,311 edges (TORO format)",
        "gtsam",
        "gtsam/Data/w10000.graph",
        "BSD (GTSAM)",
        GTSAM_INSTALL,
        _pose_graph("w10000.graph"),
    ),
    **{
        name: Dataset(
            name,
            description,
            "gtsam",
            f"gtsam/Data/{file}",
            "BSD (GTSAM)",
            GTSAM_INSTALL,
            _positions(file),
        )
        for name, (file, description) in WHOLE_POSE_GRAPHS.items()
    },
    "minnesota": Dataset(
        "minnesota",
        "Minnesota road network, 2642 junctions with their coordinates",
        "pygsp",
        "pygsp/data/pointclouds/minnesota.mat",
        "BSD (PyGSP)",
        PYGSP_INSTALL,
        _pygsp_graph("Minnesota"),
    ),
    "david-sensor-net": Dataset(
        "david-sensor-net",
        "sensor network of 500 nodes with their positions",
        "pygsp",
        "pygsp/data/pointclouds/david500.mat",
        "BSD (PyGSP)",
        PYGSP_INSTALL,
        _pygsp_graph("DavidSensorNet", N=500),
    ),
}


POSE_GRAPHS = {  # the data sets that are pose graphs, and their files in GTSAM's Data/
    "w100": "w100.graph",
    "w10000": "w10000.graph",
    **{name: file for name, (file, _) in WHOLE_POSE_GRAPHS.items()},
}


def pose_graph(name: str) -> PoseGraph:
    """The pose graph of the data set ``name`` read whole (:mod:`relest_opt.core.posefile`):
    every relative pose with its information, for :func:`relest_opt.posegraph.pose_graph`."""
    from relest_opt.core.posefile import read

    return read(pose_graph_file(name))


def pose_graph_file(name: str) -> Path:
    """Where the file of the pose-graph data set ``name`` is (GTSAM's ``Data/``); refused for
    a data set that is not a pose graph or whose package is missing."""
    dataset = info(name)
    if name not in POSE_GRAPHS:
        raise InvalidProblem(
            f"data set {name!r} is not a pose graph; the pose graphs are {', '.join(POSE_GRAPHS)}"
        )
    reason = dataset.unavailable_reason()
    if reason:
        raise DatasetUnavailable(f"data set {name!r} {reason}")
    return _gtsam_file(POSE_GRAPHS[name])


def names() -> list[str]:
    """Every known data set, whether or not its package is installed."""
    return list(DATASETS)


def available() -> dict[str, str | None]:
    """``{name: None}`` for the data sets that load here, ``{name: why not}`` for the rest."""
    return {name: dataset.unavailable_reason() for name, dataset in DATASETS.items()}


def info(name: str) -> Dataset:
    """Where the data set ``name`` comes from."""
    if name not in DATASETS:
        raise InvalidProblem(f"unknown data set {name!r}; known: {', '.join(DATASETS)}")
    return DATASETS[name]


def load(name: str, **options: object) -> Problem:
    """The data set ``name`` as a Problem (``coordinate``, ``seed`` as its loader takes)."""
    dataset = info(name)
    reason = dataset.unavailable_reason()
    if reason:
        raise DatasetUnavailable(f"data set {name!r} {reason}")
    problem = dataset.loader(**options)
    problem.origin.update(licence=dataset.licence, file=dataset.file)
    return problem
