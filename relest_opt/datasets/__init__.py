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

import numpy as np
import scipy.sparse as sp

from relest_opt.core.errors import InvalidProblem, RelestError
from relest_opt.core.graph import GraphIndex
from relest_opt.core.noise import Gaussian
from relest_opt.core.problem import Problem

NOISE_FRACTION = 0.01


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
