"""Graphs as index arrays: validation, label mapping, Laplacian assembly.

A networkx graph is read once into a :class:`GraphIndex` (node labels in a fixed order, the
undirected edges as two integer arrays). Everything numerical downstream (the Problem's views,
the spectral analysis) starts from these arrays, so the graph checks and the Laplacian
assembly exist in this one place.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from functools import cached_property

import networkx as nx
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components

from relest_opt.core.errors import InvalidProblem


@dataclass(frozen=True, eq=False)
class GraphIndex:
    """The nodes of a graph in index order and its edges as ``(u, v)`` index arrays.

    Build it with :meth:`from_networkx`, which refuses graphs the problem is not defined on.
    ``weights``, when given (a weighted family, or a networkx graph with a ``"weight"`` on
    every edge), are the edges' measurement weights for :meth:`Problem.simulate`.
    """

    nodes: tuple[Hashable, ...]
    edge_u: np.ndarray
    edge_v: np.ndarray
    weights: np.ndarray | None = None  # edge weights (inverse variances) of a weighted family

    @property
    def n(self) -> int:
        return len(self.nodes)

    @property
    def m(self) -> int:
        return int(self.edge_u.size)

    @cached_property
    def index(self) -> dict[Hashable, int]:
        """Label -> index."""
        return {label: i for i, label in enumerate(self.nodes)}

    @cached_property
    def adjacency(self) -> sp.csr_array:
        """Unweighted symmetric adjacency matrix ``A``."""
        return symmetric_adjacency(self.n, self.edge_u, self.edge_v, np.ones(self.m))

    @classmethod
    def from_networkx(cls, graph: nx.Graph) -> GraphIndex:
        """Read ``graph`` and check it is a connected simple undirected graph with n >= 2.

        Raises
        ------
        InvalidProblem
            For a directed or multi-graph, an empty or single-node graph, a self-loop, or a
            disconnected graph (the message gives the number of components).
        """
        if not isinstance(graph, nx.Graph):
            raise InvalidProblem(
                f"expected a networkx.Graph, got {type(graph).__name__}; build the network "
                "with networkx or relest_opt.topologies"
            )
        if graph.is_directed():
            raise InvalidProblem(
                "the graph is directed, but relative measurements live on an undirected "
                "graph; pass graph.to_undirected()"
            )
        if graph.is_multigraph():
            raise InvalidProblem(
                "the graph is a multigraph; parallel edges carry no extra meaning here, "
                "pass networkx.Graph(graph)"
            )
        n = graph.number_of_nodes()
        if n < 2:
            what = "empty" if n == 0 else "a single node"
            raise InvalidProblem(
                f"the graph is {what}; relative estimation needs at least two connected nodes"
            )
        nodes = tuple(graph.nodes)
        edges = list(graph.edges)
        if _labels_are_range(nodes):
            pairs = np.array(edges, dtype=np.int64).reshape(-1, 2)
        else:
            index = {label: i for i, label in enumerate(nodes)}
            pairs = np.array([(index[a], index[b]) for a, b in edges], dtype=np.int64)
            pairs = pairs.reshape(-1, 2)
        weights = None
        if edges and all("weight" in data for _, _, data in graph.edges(data=True)):
            weights = _edge_weights([data["weight"] for _, _, data in graph.edges(data=True)])
        result = cls(
            nodes=nodes, edge_u=pairs[:, 0].copy(), edge_v=pairs[:, 1].copy(), weights=weights
        )
        result._check_simple_connected()
        return result

    @classmethod
    def from_edges(
        cls,
        n: int,
        u: np.ndarray,
        v: np.ndarray,
        nodes: Sequence[Hashable] | None = None,
        weights: np.ndarray | None = None,
    ) -> GraphIndex:
        """Nodes ``0..n-1`` (labelled ``nodes`` when given) and undirected edges
        ``(u[k], v[k])`` (of weight ``weights[k]`` when given), with the checks of
        :meth:`from_networkx` plus no repeated edge; no networkx object is built."""
        u, v = _integers("u", u), _integers("v", v)
        if u.shape != v.shape:
            raise InvalidProblem(f"edge arrays differ in length ({u.size} vs {v.size})")
        if n < 2 or (u.size and (min(u.min(), v.min()) < 0 or max(u.max(), v.max()) >= n)):
            raise InvalidProblem(f"edges must join nodes 0..{n - 1} of a graph with n >= 2")
        key = np.sort(np.minimum(u, v) * n + np.maximum(u, v))
        if np.any(key[1:] == key[:-1]):
            raise InvalidProblem("an edge is listed twice; pass each undirected edge once")
        labels = tuple(range(n)) if nodes is None else tuple(nodes)
        if len(labels) != n:
            raise InvalidProblem(f"{len(labels)} node labels given for {n} nodes")
        if weights is not None:
            weights = _edge_weights(weights)
            if weights.shape != u.shape:
                raise InvalidProblem(f"{weights.size} edge weights given for {u.size} edges")
        result = cls(nodes=labels, edge_u=u, edge_v=v, weights=weights)
        result._check_simple_connected()
        return result

    @classmethod
    def from_pairs(
        cls,
        n: int,
        src: np.ndarray,
        dst: np.ndarray,
        weight: np.ndarray,
        nodes: Sequence[Hashable] | None = None,
    ) -> tuple[GraphIndex, sp.csr_array]:
        """The graph of measured pairs ``(src[k], dst[k])`` (each undirected edge once) and its
        weighted adjacency (``weight[k]`` added at both ``(src, dst)`` and ``(dst, src)``).

        One sparse assembly gives both: the edges are the adjacency's upper triangle, and its
        pattern is the unweighted adjacency the connectivity check uses.
        """
        weighted = symmetric_adjacency(n, src, dst, weight)
        upper = sp.triu(weighted, k=1, format="coo")
        labels = tuple(range(n)) if nodes is None else tuple(nodes)
        if len(labels) != n:
            raise InvalidProblem(f"{len(labels)} node labels given for {n} nodes")
        result = cls(
            nodes=labels, edge_u=upper.row.astype(np.int64), edge_v=upper.col.astype(np.int64)
        )
        pattern = sp.csr_array(
            (np.ones(weighted.nnz), weighted.indices, weighted.indptr), shape=weighted.shape
        )
        result.__dict__["adjacency"] = pattern  # the cached property, from the same assembly
        result._check_simple_connected()
        return result, weighted

    def _check_simple_connected(self) -> None:
        loops = np.flatnonzero(self.edge_u == self.edge_v)
        if loops.size:
            label = self.nodes[self.edge_u[loops[0]]]
            raise InvalidProblem(
                f"the graph has {loops.size} self-loop(s), e.g. at node {label!r}; a node "
                "cannot measure itself, remove them with "
                "graph.remove_edges_from(networkx.selfloop_edges(graph))"
            )
        # one breadth-first search from node 0 (the pattern is symmetric: no transpose) tells
        # a connected graph, 4x cheaper than labelling components; only a disconnected one
        # pays for the labels its message gives
        reached = breadth_first_order(self.adjacency, 0, directed=True, return_predecessors=False)
        if reached.size == self.n:
            return
        count, labels = connected_components(self.adjacency, directed=False)
        if count > 1:
            sizes = np.bincount(labels)
            raise InvalidProblem(
                f"the graph is disconnected ({count} components, sizes "
                f"{sorted(sizes.tolist(), reverse=True)[:5]}); states are only defined up to "
                "one constant per component, so estimate each connected component separately"
            )


def _edge_weights(raw: object) -> np.ndarray:
    """Edge weights: finite numbers > 0."""
    try:
        weights = np.asarray(raw, dtype=float).ravel()
    except (TypeError, ValueError):
        raise InvalidProblem("edge weights must be numbers") from None
    if not np.all(np.isfinite(weights) & (weights > 0)):
        raise InvalidProblem("edge weights must be finite numbers > 0 (inverse variances)")
    return weights


def _integers(name: str, raw: object) -> np.ndarray:
    """An index array: integers only (a float, NaN, complex or text entry is refused, never
    truncated)."""
    array = np.asarray(raw)
    if array.size and not np.issubdtype(array.dtype, np.integer):
        raise InvalidProblem(f"edge array {name} must hold integer node indices, got {array.dtype}")
    return array.astype(np.int64).ravel()


def _labels_are_range(nodes: Sequence[Hashable]) -> bool:
    """True when the labels are exactly the integers 0..n-1 in order (the fast path)."""
    if not all(type(label) is int for label in nodes[:1]):
        return False
    try:
        labels = np.fromiter(nodes, dtype=np.int64, count=len(nodes))
    except (TypeError, ValueError, OverflowError):
        return False
    return bool(np.array_equal(labels, np.arange(len(nodes))))


def symmetric_adjacency(n: int, u: np.ndarray, v: np.ndarray, weight: np.ndarray) -> sp.csr_array:
    """Symmetric sparse matrix with ``weight[k]`` added at ``(u[k], v[k])`` and ``(v[k], u[k])``.

    Repeated pairs are summed, which is how two directed measurements of one edge combine.
    """
    index = np.int32 if n < 2**31 - 1 else np.int64  # 32-bit indices: less memory traffic
    rows = np.concatenate([u, v]).astype(index)
    cols = np.concatenate([v, u]).astype(index)
    vals = np.concatenate([weight, weight])
    return sp.csr_array(sp.coo_array((vals, (rows, cols)), shape=(n, n)))


def laplacian(adjacency: sp.csr_array, first: int = 0) -> sp.csr_array:
    """``L = D - A`` with ``D = diag(A 1)``, for an ``A`` without diagonal entries.

    Assembled row by row in one pass (each row's diagonal entry inserted at its sorted place),
    not as the sparse difference ``D - A`` (which sorts and merges a second matrix). ``A``
    may be a block of rows ``first..first + k - 1`` of a larger adjacency (one MPI rank's):
    row ``i``'s diagonal is then at column ``first + i``.
    """
    A = sp.csr_array(adjacency)
    if not A.has_sorted_indices:
        A.sort_indices()
    n = A.shape[0]
    counts = np.diff(A.indptr)
    rows = np.repeat(np.arange(n), counts)
    degrees = np.bincount(rows, weights=A.data, minlength=n)
    # where row i's diagonal goes: after its entries with a column below first + i
    before = np.bincount(rows[A.indices < rows + first], minlength=n)
    wide = A.nnz + n >= np.iinfo(np.int32).max  # the diagonal must not overflow 32-bit indptr
    dtype = np.int64 if wide else A.indptr.dtype
    indptr = A.indptr.astype(dtype) + np.arange(n + 1, dtype=dtype)
    diagonal = indptr[:-1] + before
    keep = np.ones(A.nnz + n, dtype=bool)
    keep[diagonal] = False
    indices = np.empty(A.nnz + n, dtype=A.indices.dtype)
    data = np.empty(A.nnz + n)
    indices[keep], data[keep] = A.indices, -A.data
    indices[diagonal] = np.arange(first, first + n, dtype=A.indices.dtype)
    data[diagonal] = degrees
    L = sp.csr_array((data, indices, indptr), shape=A.shape)
    L.has_sorted_indices = True
    return L


def normalized_laplacian(adjacency: sp.csr_array) -> sp.csr_array:
    """``Lsym = I - D^-1/2 A D^-1/2`` (the paper's normalized Laplacian, Fact 1)."""
    degrees = np.asarray(adjacency.sum(axis=1)).ravel()
    scale = sp.diags_array(1.0 / np.sqrt(degrees))
    n = adjacency.shape[0]
    return sp.csr_array(sp.eye_array(n) - scale @ adjacency @ scale)


def is_bipartite(adjacency: sp.csr_array) -> bool:
    """Bipartiteness of a connected graph from its bipartite double cover.

    The double cover ``[[0, A], [A, 0]]`` of a connected graph has two components exactly when
    the graph is bipartite, and one otherwise; scipy counts them without a Python loop.
    """
    cover = sp.block_array([[None, adjacency], [adjacency, None]], format="csr")
    count, _ = connected_components(cover, directed=False)
    return bool(count == 2)


GROWTH_BALL = 1024  # nodes a probe's breadth-first ball grows to
GROWTH_SEEDS = 3
GROWTH_MAX_RADIUS = 256  # levels at most (a ring grows by 2 nodes a level)


def growth_dimension(
    csr: sp.csr_array, *, ball: int = GROWTH_BALL, seeds: int = GROWTH_SEEDS, seed: int = 0
) -> float:
    """How fast breadth-first balls grow: the median of :func:`growth_dimensions`.

    Measured: 1.0 on rings and ribbons, 1.7-2.0 on planar meshes (boundaries lower it), 2.6-2.8
    on 3-D grids, 4.3 on a random 3-regular graph, 4.8 on a 4-regular one, 7.6 on
    Barabasi-Albert graphs: balls grow exponentially on expanders, power-law and small-world
    graphs. A probe of ``seeds x ball`` nodes, whatever the graph's size (1-3 ms at 10^5),
    where a diameter costs a full breadth-first search (0.5 s at 10^6 nodes). ``csr`` is any
    matrix with the graph's pattern (the Laplacian will do: the diagonal is ignored).
    """
    return float(np.median(growth_dimensions(csr, ball=ball, seeds=seeds, seed=seed)))


ECCENTRICITY_WALK = 10_000  # predecessor steps walked before shortest_path is asked instead


def eccentricity(adjacency: sp.csr_array, source: int = 0) -> int:
    """Hops from ``source`` to the farthest node of a connected graph (symmetric
    ``adjacency``): one breadth-first search (scipy's, on the matrix as directed, which a
    symmetric pattern makes the same search without the symmetrising copy: 2.7 ms at 10^5
    nodes of a random 4-regular graph where ``shortest_path`` takes 18), then the walk back
    from the last node it reached, which is a farthest one."""
    order, parent = breadth_first_order(adjacency, source, directed=True, return_predecessors=True)
    node, hops = int(order[-1]), 0
    while node != source and hops < ECCENTRICITY_WALK:
        node, hops = int(parent[node]), hops + 1
    if node == source:
        return hops
    from scipy.sparse.csgraph import shortest_path  # a long path: one vectorised pass

    return int(shortest_path(adjacency, unweighted=True, indices=source).max())


def growth_dimensions(
    csr: sp.csr_array, *, ball: int = GROWTH_BALL, seeds: int = GROWTH_SEEDS, seed: int = 0
) -> np.ndarray:
    """``log2(|B(R)| / |B(R/2)|)`` (per doubling of the radius) at the radius ``R`` where the
    breadth-first ball first holds ``ball`` nodes (or at radius 256), one value per random
    centre (``seeds`` of them, drawn with ``seed``): a graph made of parts of different
    shapes (chimeras: a mesh joined to an expander and a star of paths) gives different
    values from different centres, which a median hides."""
    n = csr.shape[0]
    indptr, indices = csr.indptr, csr.indices
    rng = np.random.default_rng(seed)
    seen = np.zeros(n, dtype=bool)
    owner = np.empty(n, dtype=np.int64)  # deduplicates a level without sorting it
    dims = []
    for centre in rng.choice(n, size=min(seeds, n), replace=False):
        seen[:] = False
        seen[centre] = True
        frontier = np.array([centre])
        sizes = [1]
        while sizes[-1] < ball and frontier.size and len(sizes) <= GROWTH_MAX_RADIUS:
            starts, stops = indptr[frontier], indptr[frontier + 1]
            counts = stops - starts
            offsets = np.repeat(stops - np.cumsum(counts), counts) + np.arange(counts.sum())
            near = indices[offsets]
            reached = near[~seen[near]]
            slot = np.arange(reached.size)
            owner[reached] = slot  # the last write wins: each node keeps one slot
            frontier = reached[owner[reached] == slot]
            seen[frontier] = True
            sizes.append(sizes[-1] + frontier.size)
        radius = len(sizes) - 1
        if radius < 2:
            dims.append(math.inf)  # the ball was reached within one or two hops
            continue
        half = radius // 2
        dims.append(math.log(sizes[radius] / sizes[half]) / math.log(radius / half))
    return np.array(dims)
