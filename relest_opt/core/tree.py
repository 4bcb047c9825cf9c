"""A spanning tree of the measurement graph, and the flows it routes: the certificate's
yardstick (:mod:`relest_opt.core.certify`, ``docs/design.md``, "Error bound").

For a connected graph with Laplacian ``L = C^T W C`` and a demand ``q`` with ``1^T q = 0``
(a demand that does not sum to 0 is routed with its sum moved onto the root),
Thomson's principle gives ``q^T L^+ q = min { f^T W^-1 f : C^T f = q }``: any flow that
routes ``q`` bounds the energy of the potential ``L^+ q`` from above. A spanning tree routes
every demand in exactly one way, each tree edge carrying the demand of the subtree below
it, so

    q^T L^+ q  <=  sum over tree edges (i, parent i) of s_i^2 / w_i,    s_i = sum_{j below i} q_j,

computed in ``O(n)`` without solving anything (:meth:`SpanningTree.flow_norm`, its root). With known
nodes (anchors) the tree is a forest rooted at them and ``q`` need not sum to 0: the anchors
absorb it, and the bound is on ``q_F^T L_FF^-1 q_F``. The tree is also a path to a root
for every node, so the effective resistance ``R(i, j) <= R_T(i, root) + R_T(j, root)``
(Rayleigh's monotonicity): :attr:`SpanningTree.resistance` holds ``R_T(i, root)``.

The tree is the shortest-path tree from a central root in the metric of the edge
resistances ``1 / w`` (breadth-first when every weight is the same, Dijkstra otherwise), so
every ``R_T(i, root)`` is the smallest resistance of any path to the root, and heavy edges
are used where they exist. Subtree sums are taken level by level (one ``bincount`` per
depth, from the deepest up) when the tree is shallow, else as differences of prefix sums
along the tree's depth-first order, in which every subtree is one run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, depth_first_order, dijkstra

from relest_opt.core.linalg import EPS, safe_norm

LEVEL_COST = 75  # a level's bincount costs about as much as this many nodes of prefix sums


@dataclass(frozen=True)
class SpanningTree:
    """A spanning tree (a forest rooted at the anchors) of a graph, in an order where every
    node comes after its parent.

    ``order``: the nodes, roots first; ``parent_position``: the position in ``order`` of
    each position's parent (roots: -1); ``weight``: each position's edge weight to its parent
    (roots: 0); ``resistance``: ``R_T(node, root)`` by node; ``levels``: the positions where
    each depth starts (shallow trees), else None (deep trees: their sums run along the
    depth-first order, :meth:`_runs`).
    """

    order: np.ndarray
    parent_position: np.ndarray
    weight: np.ndarray
    resistance: np.ndarray
    roots: int
    levels: np.ndarray | None

    @property
    def n(self) -> int:
        return int(self.order.size)

    def subtree_sums(self, q: np.ndarray) -> np.ndarray:
        """``s`` by position: the sum of ``q`` (by node) over each position's subtree. A
        shallow tree sums level by level; a deep one takes each subtree's run of the
        depth-first order (:meth:`_runs`) as the difference of two prefix sums: one gather,
        one ``cumsum``, two gathers (1.6 ms at 10^5 nodes on a 10 x 10^4 ribbon, where
        factoring the triangular solve took 107 ms). Either way within :meth:`sum_error` of
        the exact sums."""
        if self.levels is None:
            nodes, start, end = self._runs()
            prefix = np.empty(self.n + 1)
            prefix[0] = 0.0
            np.cumsum(np.asarray(q, dtype=float)[nodes], out=prefix[1:])
            return prefix[end] - prefix[start]
        s = np.array(q, dtype=float)[self.order]
        parent, levels = self.parent_position, self.levels
        for depth in range(levels.size - 2, 0, -1):  # deepest level first; roots absorb
            a, b, c = levels[depth], levels[depth + 1], levels[depth - 1]
            s[c:a] += np.bincount(parent[a:b] - c, weights=s[a:b], minlength=a - c)
        return s

    def path_sums(self, v: np.ndarray) -> np.ndarray:
        """By position, the sum of ``v`` (by position: a value on each edge to a parent, the
        roots' ignored) along the path from the root down to it: top-down level by level,
        or on a deep tree one ``cumsum`` of each edge's value added over its subtree's run."""
        v = np.array(v, dtype=float)
        v[: self.roots] = 0.0
        if self.levels is None:
            _, start, end = self._runs()
            n = self.n
            change = np.zeros(n + 1)
            change[start] = v
            change -= np.bincount(end, weights=v, minlength=n + 1)
            return np.cumsum(change)[start]
        parent, levels = self.parent_position, self.levels
        for depth in range(1, levels.size - 1):  # parents are final before their children
            a, b = levels[depth], levels[depth + 1]
            v[a:b] += v[parent[a:b]]
        return v

    def gauge_resistance(self) -> float:
        """A bound on ``max_i u_i^T L^+ u_i``, ``u_i = e_i - 1/n`` (one root): the energy of
        the tree flow routing ``u_i``, whose edge ``e`` carries ``[i below e] - sigma_e``,
        ``sigma_e`` the share of the nodes below it, so

            E_T(u_i) = R_T(i) - 2 sum_{e on i's path} sigma_e / w_e + sum_e sigma_e^2 / w_e

        for every ``i`` at once (subtree sizes, one path sum), with room for its round-off.
        ``|v_i - mean v| <= sqrt(that) ||v||_L`` (Cauchy-Schwarz in ``L^+``), about half of
        ``2 R_max`` (any two nodes through the root) on a tree from a central root. Kept."""
        kept = self.__dict__.get("_gauge_resistance")
        if kept is not None:
            return kept
        n, r = self.n, self.roots
        share = self.subtree_sums(np.ones(n)) / n
        inverse = np.zeros(n)
        inverse[r:] = 1.0 / self.weight[r:]
        through = self.path_sums(share * inverse)
        spread = float(np.sum(share * share * inverse))
        resistance = self.resistance[self.order]
        energy = resistance - 2.0 * through + spread
        room = 8.0 * n * EPS * (float(resistance.max()) + 2.0 * float(through.max()) + spread)
        value = float(energy.max()) + room
        object.__setattr__(self, "_gauge_resistance", value)  # a cache on the frozen tree
        return value

    def sum_error(self, q: np.ndarray) -> float:
        """A bound on every subtree sum's round-off: ``n eps sum |q|`` level by level (no sum
        has more than ``n`` terms), ``3 n eps sum |q|`` as prefix differences (two prefixes,
        each within ``gamma_n sum |q|``, and their difference)."""
        return (1.0 if self.levels is not None else 3.0) * self.n * EPS * float(np.sum(np.abs(q)))

    def _runs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nodes in a depth-first order of the tree and, by position, where each
        subtree's run starts and ends in it. The order is scipy's search of the tree (its
        roots under one virtual node). A subtree's run ends where its next sibling's starts,
        or, for a last child, where its parent's run ends: resolved for every node at once by
        pointer jumping (``log2`` of the depth rounds). Laid out on first use and kept."""
        runs = self.__dict__.get("_runs_cache")
        if runs is not None:
            return runs
        n = self.n
        parent = np.where(self.parent_position >= 0, self.parent_position, n)  # n: virtual
        children = sp.csr_array((np.ones(n), (parent, np.arange(n))), shape=(n + 1, n + 1))
        found = depth_first_order(children, n, directed=True, return_predecessors=False)
        positions = np.asarray(found[1:], dtype=np.int64)  # the virtual root comes first
        start = np.empty(n + 1, dtype=np.int64)
        start[positions] = np.arange(n)
        start[n] = 0
        by_parent = positions[np.argsort(parent[positions], kind="stable")]  # siblings in order
        same = parent[by_parent[1:]] == parent[by_parent[:-1]]
        end = np.full(n + 1, -1, dtype=np.int64)  # -1: not resolved yet
        end[by_parent[:-1][same]] = start[by_parent[1:][same]]  # ends where the next begins
        end[n] = n
        jump = np.where(end >= 0, np.arange(n + 1), np.append(parent, n))
        while np.any(end[jump] < 0):
            jump = jump[jump]
        end = end[jump]
        runs = (self.order[positions], start[:n], end[:n])
        object.__setattr__(self, "_runs_cache", runs)  # a cache on the frozen tree
        return runs

    def flow_norm(self, q: np.ndarray, slack: float = 0.0) -> float:
        """``sqrt(sum_i (|s_i| + slack)^2 / w_i)`` over the tree edges, ``s`` the subtree
        sums of ``q``: the square root of the energy of the tree flow routing ``q``, the
        roots absorbing what it does not sum to; an upper bound on ``sqrt(q^T L^+ q)`` for
        ``1^T q = 0`` (module text; on ``Q q``, ``q`` with its sum moved onto the root,
        otherwise). ``slack`` widens every edge's flow (the round-off of the sums). Taken
        without squaring (``safe_norm``): flows of 1e-160 or weights of 1e200 neither
        underflow nor overflow."""
        s = self.subtree_sums(q)[self.roots :]
        with np.errstate(over="ignore", divide="ignore"):
            return safe_norm((np.abs(s) + slack) / np.sqrt(self.weight[self.roots :]))

    def absolute_flow_norm(self, bound: np.ndarray) -> float:
        """The largest :meth:`flow_norm` of any demand ``q`` with ``|q| <= bound`` (by node):
        each edge's flow is at most the subtree sum of ``bound`` (with its round-off)."""
        return self.flow_norm(np.abs(bound), slack=self.sum_error(bound))


def spanning_tree(adjacency: sp.csr_array, roots: np.ndarray | None = None) -> SpanningTree:
    """The shortest-path tree of the graph of the weighted ``adjacency`` (a Problem's, whose
    Laplacian is ``L = D - A``) in the resistance metric, from a central node
    (``roots=None``) or from the given nodes (a forest: the anchors)."""
    n = adjacency.shape[0]
    uniform = adjacency.nnz == 0 or adjacency.data.min() == adjacency.data.max()
    searched = None
    if roots is None:
        root, searched = _central(adjacency)
        roots = np.array([root])
    roots = np.asarray(roots, dtype=np.int64)
    is_root = np.zeros(n, dtype=bool)
    is_root[roots] = True
    if uniform and roots.size == 1:  # breadth-first: its order is by depth already
        order, parent = searched or _bfs(adjacency, int(roots[0]))
        position = np.empty(n, dtype=np.int64)
        position[order] = np.arange(n)
        parent_position = position[np.maximum(parent[order], 0)]
        parent_position[0] = -1
        counts = _level_counts(parent_position, n // LEVEL_COST)
        if counts is not None:
            depth = np.empty(n, dtype=np.int64)
            depth[order] = np.repeat(np.arange(counts.size), counts)
        else:
            parent[roots] = roots
            depth = _depths(parent, is_root)
        resistance = depth / (float(adjacency.data[0]) if adjacency.nnz else 1.0)
    else:
        metric = adjacency.copy()
        metric.data = 1.0 / metric.data
        distance, parent, _ = dijkstra(
            metric,
            directed=True,
            indices=roots,
            min_only=True,
            return_predecessors=True,
            unweighted=uniform,
        )
        parent = np.asarray(parent, dtype=np.int64)
        parent[is_root] = np.flatnonzero(is_root)
        depth = _depths(parent, is_root)
        order = np.lexsort((np.arange(n), depth))  # by depth: parents before children
        position = np.empty(n, dtype=np.int64)
        position[order] = np.arange(n)
        parent_position = np.where(is_root[order], -1, position[parent[order]])
        counts = np.bincount(depth, minlength=int(depth.max()) + 1)
        counts = counts if counts.size <= n // LEVEL_COST else None
        resistance = np.asarray(distance, dtype=float)
    weight = np.zeros(n)
    child = order[roots.size :]
    if uniform and adjacency.nnz:  # every edge weighs the same: no lookup of each
        weight[roots.size :] = float(adjacency.data[0])
    else:
        weight[roots.size :] = np.asarray(adjacency[child, parent[child]], dtype=float).ravel()
    levels = None if counts is None else np.concatenate([[0], np.cumsum(counts)])
    return SpanningTree(order, parent_position, weight, resistance, int(roots.size), levels)


def _bfs(adjacency: sp.csr_array, root: int) -> tuple[np.ndarray, np.ndarray]:
    """scipy's breadth-first search from ``root`` on the matrix as directed (a symmetric
    pattern makes it the undirected search without a symmetrising copy): the nodes in the
    order reached and each one's parent (the root's negative)."""
    order, parent = breadth_first_order(adjacency, root, directed=True, return_predecessors=True)
    return np.asarray(order, dtype=np.int64), np.asarray(parent, dtype=np.int64)


def _level_counts(parent_position: np.ndarray, limit: int) -> np.ndarray | None:
    """The nodes at each depth of a breadth-first tree, from its parents' positions (which
    never decrease along the search's order: level ``k + 1`` is the run of positions whose
    parent lies in level ``k``); None past ``limit`` levels (a deep tree)."""
    ends = [1]
    while ends[-1] < parent_position.size:
        if len(ends) > limit:
            return None
        ends.append(int(np.searchsorted(parent_position, ends[-1], side="left")))
    return np.diff(np.concatenate([[0], ends]))


SMALL_WORLD = 2.0  # depth of the search from node 0 at most this times log2(n): node 0 will do
WALK_SHARE = 0.2  # parents walked one by one up to this share of the nodes, at least 64
# (0.3 us a hop); beyond, pointer jumping and binary lifting (6.6 ms at 10^5 nodes, where
# walking a path's 10^5 hops took 30 ms)


def _central(
    adjacency: sp.csr_array,
) -> tuple[int, tuple[np.ndarray, np.ndarray] | None]:
    """A root that roughly halves the tree's depth, and its breadth-first search where it
    was made. A graph whose search from node 0 is shallow (a small world: depth at most
    :data:`SMALL_WORLD` ``log2 n``) keeps node 0 and that search; otherwise the middle of a
    longest path found by a double sweep (a search from node 0, then from the farthest node
    it reached)."""
    n = adjacency.shape[0]
    order, parent = _bfs(adjacency, 0)
    depth = _walk_depth(parent, int(order[-1]), int(SMALL_WORLD * math.log2(max(n, 2))) + 1)
    if depth is not None:
        return 0, (order, parent)
    far = int(order[-1])
    order, parent = _bfs(adjacency, far)
    end = int(order[-1])
    walk = max(64, int(WALK_SHARE * n))
    steps = _walk_depth(parent, end, walk)
    if steps is None:
        parent[far] = far
        is_root = np.zeros(n, dtype=bool)
        is_root[far] = True
        steps = int(_depths(parent, is_root)[end])
    return _ancestor(parent, end, steps // 2, walk), None


def _walk_depth(parent: np.ndarray, node: int, limit: int) -> int | None:
    """Hops from ``node`` up to the root (parent negative), walked; None past ``limit``."""
    hops = 0
    while parent[node] >= 0:
        if hops >= limit:
            return None
        node, hops = int(parent[node]), hops + 1
    return hops


def _ancestor(parent: np.ndarray, node: int, steps: int, walk: int) -> int:
    """The ``steps``-th ancestor of ``node``: walked, or by binary lifting beyond ``walk``."""
    if steps <= walk:
        for _ in range(steps):
            node = int(parent[node])
        return node
    ancestor = np.where(parent >= 0, parent, np.arange(parent.size))
    while steps:
        if steps & 1:
            node = int(ancestor[node])
        steps >>= 1
        if steps:
            ancestor = ancestor[ancestor]
    return node


def _depths(parent: np.ndarray, is_root: np.ndarray) -> np.ndarray:
    """Hops from every node to its root (pointer jumping: ``log2`` of the height rounds)."""
    depth = (~is_root).astype(np.int64)
    ancestor = parent.copy()
    while not np.all(is_root[ancestor]):
        depth = depth + depth[ancestor]
        ancestor = ancestor[ancestor]
    return depth


class GrownTree:
    """A :class:`SpanningTree` kept spanning while the graph grows (``relest_opt.stream``):
    a node that joins hangs from a node already in the tree by one of its own edges
    (:meth:`hang`), and a new measurement on a tree edge adds its weight to that edge
    (:meth:`strengthen`). Any spanning tree is sound for the certificate (module text:
    every tree routes every demand, and its path resistances bound the effective ones by
    Rayleigh's monotonicity), so the grown tree is as sound as a fresh one, only less sharp:
    resistances to the root are those at hanging, never lowered by a later measurement (an
    upper bound on the tree's own, as is a light edge's flow energy).

    The base tree's nodes (``0..n_base - 1``) keep its order and sums; the ``k`` that joined
    since are a forest hanging from it, whose subtree sums are one product with the ``k x
    k`` 0/1 matrix of who is below whom (``below[i, j]``: the ``j``-th joined node in the
    subtree of the ``i``-th), each joined root's total then added to its base parent's
    demand. ``capacity`` bounds ``k`` (:attr:`full`: time for a fresh tree)."""

    def __init__(self, base: SpanningTree, capacity: int = 512) -> None:
        self.base = base
        self.n_base = n = base.n
        self.weight = base.weight.copy()  # by position: the base tree's, then joined order
        self.resistance = base.resistance.copy()  # R_T(node, root), by node
        self.parent = np.full(n, -1, dtype=np.int64)  # by node
        self.parent[base.order[base.roots :]] = base.order[base.parent_position[base.roots :]]
        self.position = np.empty(n, dtype=np.int64)  # by node: its index into weight
        self.position[base.order] = np.arange(n)
        self.joined = np.empty(0, dtype=np.int64)  # the joined nodes, in hanging order
        self.capacity = int(capacity)
        self.below = np.zeros((self.capacity, self.capacity))

    @property
    def k(self) -> int:
        return int(self.joined.size)

    @property
    def n(self) -> int:
        return self.n_base + self.k

    @property
    def full(self) -> bool:
        return self.k >= self.capacity

    def holds(self, size: int) -> np.ndarray:
        """Which of the nodes ``0..size - 1`` are in the tree."""
        held = np.zeros(size, dtype=bool)
        held[: self.n_base] = True
        held[self.joined[self.joined < size]] = True
        return held

    def hang(self, nodes: np.ndarray, parents: np.ndarray, weights: np.ndarray) -> None:
        """Hang ``nodes`` (not in the tree, each once) from ``parents`` (each in the tree
        already) by edges of ``weights``."""
        nodes = np.asarray(nodes, dtype=np.int64)
        parents = np.asarray(parents, dtype=np.int64)
        k, j = self.k, nodes.size
        if k + j > self.capacity:
            raise ValueError("the grown tree is full; make a fresh one")
        size = max(self.parent.size, int(nodes.max(initial=-1)) + 1)
        for name, fill in (("parent", -1), ("position", -1), ("resistance", np.inf)):
            old = getattr(self, name)
            if old.size < size:
                setattr(self, name, np.concatenate([old, np.full(size - old.size, fill)]))
        columns = k + np.arange(j)
        self.parent[nodes] = parents
        self.position[nodes] = self.n_base + columns
        self.weight = np.concatenate([self.weight, weights])
        self.resistance[nodes] = self.resistance[parents] + 1.0 / weights
        joined = parents >= self.n_base  # below every ancestor of its joined parent
        above = self.position[parents[joined]] - self.n_base
        self.below[:k, columns[joined]] = self.below[:k, above]
        self.below[columns, columns] = 1.0
        self.joined = np.concatenate([self.joined, nodes])

    def strengthen(self, a: np.ndarray, b: np.ndarray, weights: np.ndarray) -> None:
        """Add ``weights`` to the tree edges among the pairs ``(a, b)`` (others ignored)."""
        up = self.parent[a] == b  # a's edge to its parent
        down = self.parent[b] == a
        on = up | down
        child = np.where(up, a, b)[on]
        np.add.at(self.weight, self.position[child], weights[on])

    def subtree_sums(self, q: np.ndarray) -> np.ndarray:
        """The subtree sums of ``q`` (by node) by index into :attr:`weight` (module text)."""
        n0, k = self.n_base, self.k
        joined = self.below[:k, :k] @ q[self.joined]
        demand = np.array(q[:n0], dtype=float)
        parents = self.parent[self.joined]
        tops = np.flatnonzero(parents < n0)
        np.add.at(demand, parents[tops], joined[tops])
        return np.concatenate([self.base.subtree_sums(demand), joined])

    def flow_norm(self, q: np.ndarray, slack: float = 0.0) -> float:
        """:meth:`SpanningTree.flow_norm` on the grown tree."""
        s = self.subtree_sums(q)
        roots = self.base.roots  # positions 0..roots-1: no edge above them
        with np.errstate(over="ignore", divide="ignore"):
            return safe_norm((np.abs(s[roots:]) + slack) / np.sqrt(self.weight[roots:]))

    def sum_error(self, q: np.ndarray) -> float:
        """A bound on every subtree sum's round-off: ``4 n eps sum |q|``, room for the base
        tree's sums of any kind (level by level, triangular solve or prefix differences,
        each within ``3 n eps`` of the demand's size) and for the joined forest's products
        and totals added into the base's demand (no sum has more than ``n`` terms)."""
        return 4.0 * self.n * float(np.finfo(float).eps) * float(np.sum(np.abs(q)))

    def absolute_flow_norm(self, bound: np.ndarray) -> float:
        """:meth:`SpanningTree.absolute_flow_norm` on the grown tree, the sums' round-off as
        slack."""
        return self.flow_norm(np.abs(bound), slack=self.sum_error(bound))
