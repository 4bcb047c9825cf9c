"""Graph families built straight as index arrays, for sizes where networkx is the bottleneck.

At 10^6 nodes networkx needs seconds to build a ring or a grid and 18 s for a random 4-regular
graph, then more to hand its edges over; these builders make the
:class:`~relest_opt.core.graph.GraphIndex` with a few numpy calls, node for node the same
graphs as the networkx versions of :mod:`relest_opt.graphs.families`.

``expander:N:D[:seed=S]`` is a random ``D``-regular graph for even ``D``: the union of ``D/2``
random Hamiltonian cycles, redrawn until it is simple. This model is contiguous to the uniform
random ``D``-regular graph (Kim and Wormald, 2001), so its properties that hold with high
probability (expansion, second eigenvalue near ``2 sqrt(D - 1)``) are those of the uniform one.

The hard families of the Laplacian-solver literature (Gao, Kyng and Spielman, "Robust and
practical solution of Laplacian equations by approximate elimination", 2023): ``grid3``
(3-D grid), ``wgrid`` (a 2-D grid with log-uniform weights over ``[1/S, S]``: high
contrast), ``aniso`` (a 2-D grid whose vertical edges weigh ``R`` times the horizontal:
anisotropic), ``ba`` (Barabasi-Albert preferential attachment: power-law degrees),
``rgg:N:DEG`` (random geometric graph of mean degree ``DEG``), ``delaunay`` (the Delaunay
triangulation of random points), ``ribbon`` (a thin grid: large diameter) and ``chimera`` (a
seeded composition of those: weighted grids, expanders and stars of paths joined by a few
edges). Each is built with numpy (and scipy's k-d tree or qhull) without a Python loop over
nodes or edges.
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
    ``families.grid``."""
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
    seen = np.empty(0, dtype=np.int64)  # the accepted cycles' edge keys, sorted
    for k in range(d // 2):
        for _ in range(MAX_DRAWS):
            cycle = rng.permutation(n)
            u, v = cycle, np.roll(cycle, -1)
            key = np.sort(np.minimum(u, v) * n + np.maximum(u, v))
            if not _meets(key, seen):
                break
        else:
            raise InvalidProblem(
                f"expander:{n}:{d}: no simple draw in {MAX_DRAWS} tries; use a smaller d"
            )
        us.append(u)
        vs.append(v)
        if k + 1 < d // 2:  # a cycle's keys are distinct and none is seen: sorted, no union
            seen = np.sort(np.concatenate([seen, key]))
    return _index(n, np.concatenate(us), np.concatenate(vs))


def _meets(keys: np.ndarray, seen: np.ndarray) -> bool:
    """Whether any of ``keys`` is in the sorted ``seen`` (``np.isin(...).any()`` by binary
    search: numpy's hashed ``union1d`` and ``isin`` took seconds a cycle at 10^6 nodes)."""
    if not seen.size:
        return False
    at = np.minimum(np.searchsorted(seen, keys), seen.size - 1)
    return bool((seen[at] == keys).any())


def rgg_index(n: int, deg: float | None = None, seed: int | None = 0) -> GraphIndex:
    """Random geometric graph: ``n`` points uniform in the unit square, joined when closer
    than ``r``. By default at the connectivity scale, ``r = sqrt(2 log n / (pi n))``
    (expected degree ``2 log n``, above the connectivity threshold ``log n``: connected with
    probability about ``1 - 1/n``), redrawn from the same generator until connected. With a
    mean degree ``deg``, ``r = sqrt(deg / (pi n))``; below the connectivity scale the graph is
    then its largest connected component, relabelled ``0..n'-1`` (``n' < n``). Pairs come
    from a k-d tree (``scipy.spatial.cKDTree.query_pairs``), no Python loop.
    """
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    check_count("rgg", "n", n, 10)
    rng = np.random.default_rng(seed)
    if deg is not None:
        if not isinstance(deg, (int, float)) or isinstance(deg, bool) or not 1 <= deg < n - 1:
            raise InvalidProblem(f"rgg: deg must be a number in [1, n - 1), got {deg!r}")
        radius = float(np.sqrt(deg / (np.pi * n)))
        pairs = cKDTree(rng.random((n, 2))).query_pairs(radius, output_type="ndarray")
        return _largest_component(n, pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64))
    radius = float(np.sqrt(2.0 * np.log(n) / (np.pi * n)))
    for _ in range(MAX_DRAWS):
        points = rng.random((n, 2))
        pairs = cKDTree(points).query_pairs(radius, output_type="ndarray").astype(np.int64)
        index = GraphIndex(nodes=tuple(range(n)), edge_u=pairs[:, 0], edge_v=pairs[:, 1])
        if connected_components(index.adjacency, directed=False)[0] == 1:
            return _index(n, pairs[:, 0], pairs[:, 1])
    raise InvalidProblem(f"rgg:{n}: no connected draw in {MAX_DRAWS} tries from seed {seed}")


def grid3_index(a: int, b: int, c: int) -> GraphIndex:
    """The ``a x b x c`` grid; node ``(i * b + j) * c + k`` sits at ``(i, j, k)``."""
    for name, value in (("a", a), ("b", b), ("c", c)):
        check_count("grid3", name, value, 1)
    if a * b * c < 2:
        raise InvalidProblem("grid3 needs at least two nodes")
    ids = np.arange(a * b * c, dtype=np.int64).reshape(a, b, c)
    u = np.concatenate([ids[:-1].ravel(), ids[:, :-1].ravel(), ids[:, :, :-1].ravel()])
    v = np.concatenate([ids[1:].ravel(), ids[:, 1:].ravel(), ids[:, :, 1:].ravel()])
    return _index(a * b * c, u, v)


def wgrid_index(rows: int, cols: int, spread: float = 1e4, seed: int | None = 0) -> GraphIndex:
    """The ``rows x cols`` grid with weights log-uniform over ``[1/spread, spread]``."""
    base = grid_index(rows, cols)
    _check_positive("wgrid", "spread", spread, 1.0)
    rng = np.random.default_rng(seed)
    weights = np.exp(rng.uniform(-np.log(spread), np.log(spread), base.m))
    return GraphIndex.from_edges(base.n, base.edge_u, base.edge_v, weights=weights)


def aniso_index(rows: int, cols: int, ratio: float = 1e3) -> GraphIndex:
    """The ``rows x cols`` grid, horizontal edges of weight 1 and vertical ones ``ratio``."""
    base = grid_index(rows, cols)
    _check_positive("aniso", "ratio", ratio, 0.0)
    horizontal = rows * (cols - 1)  # grid_index lists the horizontal edges first
    weights = np.where(np.arange(base.m) < horizontal, 1.0, float(ratio))
    return GraphIndex.from_edges(base.n, base.edge_u, base.edge_v, weights=weights)


def ribbon_index(rows: int, cols: int) -> GraphIndex:
    """A thin grid, ``rows`` much smaller than ``cols`` (e.g. ``ribbon:10:100000``): a graph
    of large diameter, where direct factorization beats iterations."""
    if rows > cols:
        raise InvalidProblem(f"ribbon: rows ({rows}) must not exceed cols ({cols})")
    return grid_index(rows, cols)


def ba_index(n: int, m: int, seed: int | None = 0) -> GraphIndex:
    """Barabasi-Albert preferential attachment: each new node joins ``m`` earlier ones chosen
    with probability proportional to their degree (power-law degrees, hubs of degree ~
    ``m sqrt(n)``). Batagelj and Brandes' linear algorithm, vectorised: slot ``2k + 1`` of the
    edge list copies a uniformly chosen earlier slot, resolved by pointer jumping; self-loops
    are dropped and repeated edges merged (a node then has fewer than ``m`` new neighbours;
    networkx's version redraws instead)."""
    check_count("ba", "n", n, 3)
    check_count("ba", "m", m, 1)
    if m >= n:
        raise InvalidProblem(f"ba: m={m} must be below n={n}")
    rng = np.random.default_rng(seed)
    total = n * m
    slots = np.empty(2 * total, dtype=np.int64)
    slots[0::2] = np.repeat(np.arange(n, dtype=np.int64), m)
    # slot 2k + 1 copies the earlier slot pointer[k] < 2k (slot 1 copies slot 0); a pointer to
    # an odd slot is followed on, to strictly earlier slots, until it reaches an even one
    pointer = np.floor(rng.random(total) * (2 * np.arange(total))).astype(np.int64)
    target = pointer.copy()
    odd = target % 2 == 1
    while odd.any():
        target[odd] = pointer[target[odd] // 2]
        odd = target % 2 == 1
    slots[1::2] = slots[target]
    u, v = slots[0::2], slots[1::2]
    keep = u != v
    return _unique_edges(n, u[keep], v[keep])


def delaunay_index(n: int, seed: int | None = 0) -> GraphIndex:
    """The Delaunay triangulation of ``n`` points uniform in the unit square (qhull, through
    ``scipy.spatial.Delaunay``): planar, mean degree below 6, every face a triangle."""
    from scipy.spatial import Delaunay

    check_count("delaunay", "n", n, 3)
    rng = np.random.default_rng(seed)
    simplices = Delaunay(rng.random((n, 2))).simplices.astype(np.int64)
    u = np.concatenate([simplices[:, 0], simplices[:, 1], simplices[:, 2]])
    v = np.concatenate([simplices[:, 1], simplices[:, 2], simplices[:, 0]])
    return _unique_edges(n, u, v)


def chimera_index(n: int, seed: int | None = 0) -> GraphIndex:
    """A seeded composition of the hard families, in the spirit of Gao, Kyng and Spielman's
    chimeras: a high-contrast grid (about n/2 nodes, weights over [1e-3, 1e3]), a random
    4-regular expander (n/4) and a star of paths (the rest: a hub and paths of about
    sqrt(n/4) nodes), each piece's weights scaled by a log-uniform factor over [1e-2, 1e2],
    joined by about sqrt(n) random edges of random weights."""
    check_count("chimera", "n", n, 40)
    rng = np.random.default_rng(seed)
    side = max(2, int(np.sqrt(n / 2)))
    grid = wgrid_index(side, side, spread=1e3, seed=int(rng.integers(2**31)))
    size = max(6, n // 4)
    expander = expander_index(size, 4, seed=int(rng.integers(2**31)))
    rest = max(3, n - grid.n - expander.n)
    length = max(1, int(np.sqrt(rest)))
    others = np.arange(1, rest, dtype=np.int64)
    parent = np.where((others - 1) % length == 0, 0, others - 1)  # paths hanging off node 0
    pieces = [
        (grid.edge_u, grid.edge_v, grid.weights),
        (expander.edge_u, expander.edge_v, np.ones(expander.m)),
        (others, parent, np.ones(others.size)),
    ]
    sizes = np.array([grid.n, expander.n, rest])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    us, vs, ws = [], [], []
    for (u, v, w), start in zip(pieces, starts, strict=True):
        scale = np.exp(rng.uniform(-np.log(1e2), np.log(1e2)))
        us.append(u + start)
        vs.append(v + start)
        ws.append(w * scale)
    total = int(sizes.sum())
    bridges = max(3, int(np.sqrt(total)))
    piece = rng.integers(0, 3, size=(bridges, 2))
    piece[:, 1] = (piece[:, 0] + 1 + rng.integers(0, 2, bridges)) % 3  # between two pieces
    pick = starts[piece] + (rng.random((bridges, 2)) * sizes[piece]).astype(np.int64)
    us.append(pick[:, 0])
    vs.append(pick[:, 1])
    ws.append(np.exp(rng.uniform(-np.log(1e3), np.log(1e3), bridges)))
    return _unique_edges(total, np.concatenate(us), np.concatenate(vs), np.concatenate(ws))


def _unique_edges(
    n: int, u: np.ndarray, v: np.ndarray, weights: np.ndarray | None = None
) -> GraphIndex:
    """The graph of these edges, each undirected pair once (the first weight kept)."""
    low, high = np.minimum(u, v), np.maximum(u, v)
    _, first = np.unique(low * n + high, return_index=True)
    return GraphIndex.from_edges(
        n, low[first], high[first], weights=None if weights is None else weights[first]
    )


def _largest_component(n: int, u: np.ndarray, v: np.ndarray) -> GraphIndex:
    """The largest connected component of the graph of edges ``(u, v)``, relabelled."""
    from scipy.sparse.csgraph import connected_components

    adjacency = GraphIndex(nodes=tuple(range(n)), edge_u=u, edge_v=v).adjacency
    _, labels = connected_components(adjacency, directed=False)
    giant = np.argmax(np.bincount(labels))
    keep = labels == giant
    new = np.cumsum(keep) - 1
    inside = keep[u] & keep[v]
    return _index(int(keep.sum()), new[u[inside]], new[v[inside]])


def _check_positive(family: str, name: str, value: object, low: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > low:
        raise InvalidProblem(f"{family}: {name} must be a number > {low:g}, got {value!r}")
    if not np.isfinite(value):
        raise InvalidProblem(f"{family}: {name} must be finite, got {value!r}")


def check_count(family: str, name: str, value: object, low: int) -> None:
    """A family's integer argument ``>= low``, or InvalidProblem naming the family."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
        raise InvalidProblem(f"{family}: {name} must be an integer >= {low}, got {value!r}")


def _index(n: int, u: np.ndarray, v: np.ndarray) -> GraphIndex:
    return GraphIndex.from_edges(n, u, v)
