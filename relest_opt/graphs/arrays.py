"""Graph families built straight as index arrays, for sizes where networkx is the bottleneck.

At 10^6 nodes networkx needs seconds to build a ring or a grid and 18 s for a random 4-regular
graph, then more to hand its edges over; these builders make the
:class:`~relest_opt.core.graph.GraphIndex` with a few numpy calls, node for node the same
graphs as the networkx versions of :mod:`relest_opt.graphs.families`.

``expander:N:D[:seed=S]`` is a random ``D``-regular graph for even ``D``: the union of ``D/2``
random Hamiltonian cycles, redrawn until it is simple. This model is contiguous to the uniform
random ``D``-regular graph (Kim and Wormald, 2001), so its properties that hold with high
probability (expansion, second eigenvalue near ``2 sqrt(D - 1)``) are those of the uniform one.
"""

from __future__ import annotations

import numpy as np

from relest_opt.core.errors import InvalidProblem
from relest_opt.core.graph import GraphIndex

MAX_DRAWS = 2000


def ring_index(n: int) -> GraphIndex:
    """The ring ``C_n``: node ``i`` joined to ``i + 1 mod n``."""
    check_count("ring", "n", n, 3)
    u = np.arange(n, dtype=np.int64)
    return _index(n, u, (u + 1) % n)


def grid_index(rows: int, cols: int | None = None) -> GraphIndex:
    """The ``rows x cols`` grid; node ``r * cols + c`` sits at ``(r, c)``, as in
    ``topologies.grid``."""
    cols = rows if cols is None else cols
    check_count("grid", "rows", rows, 1)
    check_count("grid", "cols", cols, 1)
    if rows * cols < 2:
        raise InvalidProblem("grid needs at least two nodes")
    ids = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols)
    u = np.concatenate([ids[:, :-1].ravel(), ids[:-1, :].ravel()])
    v = np.concatenate([ids[:, 1:].ravel(), ids[1:, :].ravel()])
    return _index(rows * cols, u, v)


def expander_index(n: int, d: int, seed: int | None = 0) -> GraphIndex:
    """Random ``d``-regular graph, ``d`` even: the union of ``d/2`` random Hamiltonian cycles.

    Each cycle is redrawn (from the same seeded generator) until it shares no edge with the
    earlier ones: the ``k``-th cycle meets about ``2 (k - 1)`` earlier edges on average, so it
    is accepted with probability about ``exp(-2 (k - 1))`` (``d = 4``: 1 in 7.4 draws).
    """
    check_count("expander", "n", n, 5)
    check_count("expander", "d", d, 2)
    if d % 2 or d >= n - 1:
        raise InvalidProblem(
            f"expander: d={d} must be even and below n - 1 = {n - 1} (a union of d/2 "
            "Hamiltonian cycles); for odd d use 'regular:N:D'"
        )
    rng = np.random.default_rng(seed)
    us: list[np.ndarray] = []
    vs: list[np.ndarray] = []
    seen = np.empty(0, dtype=np.int64)
    for _ in range(d // 2):
        for _ in range(MAX_DRAWS):
            cycle = rng.permutation(n)
            u, v = cycle, np.roll(cycle, -1)
            key = np.minimum(u, v) * n + np.maximum(u, v)
            if not np.isin(key, seen, assume_unique=True).any():
                break
        else:
            raise InvalidProblem(
                f"expander:{n}:{d}: no simple draw in {MAX_DRAWS} tries; use a smaller d"
            )
        us.append(u)
        vs.append(v)
        seen = np.union1d(seen, key)
    return _index(n, np.concatenate(us), np.concatenate(vs))


def rgg_index(n: int, seed: int | None = 0) -> GraphIndex:
    """Random geometric graph at the connectivity scale: ``n`` points uniform in the unit
    square, joined when closer than ``r = sqrt(2 log n / (pi n))`` (expected degree
    ``2 log n``, above the connectivity threshold ``log n``: connected with probability about
    ``1 - 1/n``); redrawn from the same generator until connected. Pairs come from a k-d tree
    (``scipy.spatial.cKDTree.query_pairs``), no Python loop; the points are not kept.
    """
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    check_count("rgg", "n", n, 10)
    rng = np.random.default_rng(seed)
    radius = float(np.sqrt(2.0 * np.log(n) / (np.pi * n)))
    for _ in range(MAX_DRAWS):
        points = rng.random((n, 2))
        pairs = cKDTree(points).query_pairs(radius, output_type="ndarray").astype(np.int64)
        index = GraphIndex(nodes=tuple(range(n)), edge_u=pairs[:, 0], edge_v=pairs[:, 1])
        if connected_components(index.adjacency, directed=False)[0] == 1:
            return _index(n, pairs[:, 0], pairs[:, 1])
    raise InvalidProblem(f"rgg:{n}: no connected draw in {MAX_DRAWS} tries from seed {seed}")


def check_count(family: str, name: str, value: object, low: int) -> None:
    """A family's integer argument ``>= low``, or InvalidProblem naming the family."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
        raise InvalidProblem(f"{family}: {name} must be an integer >= {low}, got {value!r}")


def _index(n: int, u: np.ndarray, v: np.ndarray) -> GraphIndex:
    return GraphIndex.from_edges(n, u, v)
