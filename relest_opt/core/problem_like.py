"""What the core reads of a problem it may not hold whole: :class:`ProblemLike`.

A :class:`~relest_opt.core.problem.Problem` is one. So is an MPI rank's part of a problem
(``relest_opt.parallel.mpi.RankProblem``), which holds the whole graph's structure, its size
and anchors, and only the measured pairs that touch the rank's nodes: the core's functions
that such a part meets take a ``ProblemLike`` (the error bound from ranks' ingredients,
``certify.bound_of``; the verdict on a measured check, ``solve.judge`` with ``measured``;
the options' checks, ``solve.checked_options``; the schemes' parameters and budgets,
``kit.consensus``; the spectra, through ``derived``; a record's description,
``Record.describe``). Whatever needs all the pairs (the matrices, the gradient, the
residual) is not here: those take a ``Problem``.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any, Protocol, runtime_checkable

import networkx as nx
import numpy as np

from relest_opt.core.graph import GraphIndex


@runtime_checkable
class ProblemLike(Protocol):
    """The members of a problem the core reads where it may hold only part of one
    (``isinstance`` tells one from a networkx graph: ``spectral_summary``)."""

    @property
    def n(self) -> int:
        """Number of agents."""
        ...

    @property
    def m(self) -> int:
        """Number of undirected edges."""
        ...

    @property
    def n_measurements(self) -> int:
        """Number of measured ordered pairs, of the whole problem."""
        ...

    @property
    def structure(self) -> GraphIndex:
        """The unweighted graph as index arrays (the hop distances of Chung's bound)."""
        ...

    @property
    def anchored(self) -> bool:
        """Whether some nodes' states are known."""
        ...

    @property
    def coupled(self) -> bool:
        """Whether a ``d x d`` information per measurement couples the coordinates."""
        ...

    anchor_index: np.ndarray  # the known nodes, in node order
    anchor_values: np.ndarray  # their values
    graph: nx.Graph | None  # the networkx graph, where the problem was built from one
    origin: dict[str, Any]  # where the problem came from (source, seed, noise)

    def derived(
        self, key: Hashable, compute: Callable[[], Any], *, keep: bool = False, graph: bool = False
    ) -> Any:
        """A quantity derived once and kept (:class:`relest_opt.core.derived.DerivedCache`)."""
        ...

    def known(self, *matches: Any) -> Any | None:
        """The first derived quantity held now whose key one of ``matches`` accepts."""
        ...

    def check_vector(self, x: Any, name: str = "x") -> np.ndarray:
        """``x`` as a finite vector of one value per node (an option such as ``x0``)."""
        ...
