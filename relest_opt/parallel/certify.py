"""The core's error bound computed over the MPI ranks (issue 36, item 3): no rank builds the
whole problem to certify an answer.

:func:`relest_opt.core.certify.error_bound` bounds ``max_i |e_i - mean e|`` by a correction
``d`` (a few preconditioned CG steps on ``L d = r``) plus ``sqrt(2 R_max)`` times the
tree-flow norm of the remainder ``q = r - L d`` (Thomson's principle) and the round-off
terms (``docs/design.md``, "Error bound"). Every piece is a sum over nodes, a mat-vec or a
pass over a spanning tree, so each rank computes it on its rows (:func:`error_bound_over_ranks`,
with the core's own pieces: ``residual_sums``, ``corrected`` through a rank's
:class:`~relest_opt.core.certify.Space`, ``round_off``, ``tree_weight``, ``verdict``):

* the residual ``r = C^T f / 2`` on a rank's rows from the pairs that touch its nodes (each
  rank holds all of them) and the halo's states; the fluxes' energy counted once a pair (on
  the rank of its ``dst``), the ranks' norms combined by one ``allgather``;
* the correction steps: Jacobi-preconditioned CG with the halo mat-vec and allreduce dot
  products (the core's Jacobi, which it takes above ``FACTOR_MAX_NODES`` nodes);
* the spanning tree (:class:`RankTree`): the breadth-first tree of the search over the ranks
  (:func:`relest_opt.parallel.search.breadth_first`) from a central root, each node's parent
  its least-index neighbour one level up (any spanning tree is sound: its path resistances
  bound the effective ones by Rayleigh's monotonicity, its flows route every demand); the
  subtree sums bottom-up level by level, each level's sums of children whose parent is on
  another rank sent to it (a reverse halo exchange, only at levels and between ranks that
  have such edges); the resistance to the root top-down, the same messages the other way;
  the flow energy by one ``allgather`` of the ranks' norms.

With the same tree and the Jacobi preconditioner the in-process bound is the same number up
to the order of additions (tested). The extended-precision pass of the residual is made as
the core makes it (each rank's rows in ``np.longdouble``). With known nodes the tree is a
forest from the anchors (one search from all of them), the equations are the free rows (the
anchors' rows and Jacobi's entries zero), no mean is removed, the factor is ``sqrt(R_max)``
and the anchors' drift ``|x_A - a|`` joins the round-off and the floor, as in the core.
Vector states are not covered (:func:`covers`): the caller uses the core's bound on the
whole problem (or reports the run uncertified).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from relest_opt.core.certify import (
    CANCELLED,
    LONG_EPS,
    MIN_STEPS,
    STEP_SHARE,
    ErrorBound,
    Space,
    corrected,
    flux_round_off,
    incidence_of,
    residual_sums,
    round_off,
    rounding_matters,
    tree_weight,
    verdict,
)
from relest_opt.core.linalg import EPS, safe_norm
from relest_opt.parallel.search import ROWS_CHUNK, _halo_values, breadth_first
from relest_opt.parallel.watchdog import waitall

TAG_PLAN, TAG_UP, TAG_DOWN, TAG_HALO = 21, 22, 23, 24


def _norm_over(comm: Any, local: float) -> float:
    """The 2-norm of a vector whose pieces' norms the ranks hold (``safe_norm`` of theirs),
    with room for the combination's round-off."""
    return safe_norm(np.array(comm.allgather(float(local)))) * (1.0 + 4.0 * EPS)


@dataclass
class _Link:
    """Tree edges between this rank and rank ``q``: ``positions`` (here, sorted) and
    ``starts`` (where each depth begins among them, by the child's depth)."""

    positions: np.ndarray
    starts: np.ndarray

    def at(self, depth: int) -> np.ndarray:
        return self.positions[self.starts[depth] : self.starts[depth + 1]]


class RankTree:
    """A rank's part of a breadth-first spanning tree over the ranks (module text): its nodes
    in an order by depth (``order``: local indices; ``starts``: where each depth begins, the
    same number of levels on every rank), each position's parent position when the parent
    is here (``parent``, -1 where it is on another rank or a root), the tree edge's weight
    (``weight``, the adjacency's, 0 at the root), and the links to other ranks: ``children``
    (my children whose parent is on rank ``q``) and ``parents`` (my nodes that are parents of
    rank ``q``'s children, once per child, in that rank's order)."""

    def __init__(
        self, comm: Any, rows: Any, part: Any, bounds: np.ndarray, n: int, root: Any
    ) -> None:
        search = breadth_first(comm, rows, part, root)  # root: a position, or the anchors'
        if search.reached != n:
            raise RuntimeError(f"the search from {root} reached {search.reached} of {n} nodes")
        self.comm, self.part, self.n = comm, part, n
        level = search.level
        k, lo, hi = part.size, part.lo, part.hi
        halo_level = _halo_values(comm, part, level, tag=TAG_HALO)
        parent, weight = _parents(rows.A, lo, hi, level, halo_level, part.halo)
        self.depth, self.parent_of = level, parent  # by local index: parent's position, or -1
        self.levels = search.levels
        order = np.argsort(level, kind="stable")
        self.order = order
        self.starts = np.searchsorted(level[order], np.arange(self.levels + 1))
        position = np.empty(k, dtype=np.int64)
        position[order] = np.arange(k)
        p = parent[order]
        own = (p >= lo) & (p < hi)
        self.parent = np.where(own, position[np.where(own, p - lo, 0)], -1)
        self.weight = weight[order]
        self.roots_here = int(self.starts[1])  # the roots here: positions 0.. (depth 0)
        remote = np.flatnonzero((p >= 0) & ~own)
        owner = np.searchsorted(bounds, p[remote], side="right") - 1
        depth = level[order]
        neighbours = sorted(set(part.receives) | set(part.sends))
        self.children: dict[int, _Link] = {}
        outgoing = {}
        for q in neighbours:
            mine = remote[owner == q]
            self.children[q] = _Link(mine, np.searchsorted(depth[mine], np.arange(self.levels + 1)))
            outgoing[q] = np.concatenate([depth[mine], p[mine]]).astype(np.int64)
        incoming = _exchange_arrays(comm, outgoing, neighbours)
        self.parents: dict[int, _Link] = {}
        for q in neighbours:
            half = incoming[q].size // 2
            their_depth, their_parent = incoming[q][:half], incoming[q][half:]
            self.parents[q] = _Link(
                position[their_parent - lo],
                np.searchsorted(their_depth, np.arange(self.levels + 1)),
            )
        self.resistance_max = self._largest_resistance()

    def _largest_resistance(self) -> float:
        """``R_max``: the largest tree resistance to the root (:meth:`_path_sums` of each
        edge's resistance)."""
        from mpi4py import MPI

        R = self._path_sums(self._inverse())
        return float(self.comm.allreduce(float(R.max()) if R.size else 0.0, op=MPI.MAX))

    def _inverse(self) -> np.ndarray:
        """Each position's edge resistance ``1 / w`` (the root's 0)."""
        inverse = np.zeros(self.order.size)
        np.divide(1.0, self.weight, out=inverse, where=self.weight > 0)
        return inverse

    def _path_sums(self, v: np.ndarray) -> np.ndarray:
        """``SpanningTree.path_sums`` over the ranks: top-down (depth order), the parents on
        other ranks sending their sums level by level."""
        S = np.zeros(self.order.size)
        for depth in range(1, self.levels):
            a, b = self.starts[depth], self.starts[depth + 1]
            received = self._swap(depth, S, self.parents, self.children, TAG_DOWN)
            p = self.parent[a:b]
            local = p >= 0
            S[a:b][local] = S[p[local]] + v[a:b][local]
            for q, values in received.items():
                at = self.children[q].at(depth)
                S[at] = values + v[at]
        return S

    def gauge_resistance(self) -> float:
        """``SpanningTree.gauge_resistance`` over the ranks: the subtree sizes bottom-up, the
        path sums of ``sigma_e / w_e`` top-down, ``sum_e sigma_e^2 / w_e`` and the largest
        by allreduce."""
        from mpi4py import MPI

        share = self.subtree_sums(np.ones(self.order.size)) / self.n
        share[: self.roots_here] = 0.0  # no edge above the root
        inverse = self._inverse()
        resistance = self._path_sums(inverse)
        through = self._path_sums(share * inverse)
        spread = float(self.comm.allreduce(float(np.sum(share * share * inverse))))
        energy = resistance - 2.0 * through + spread
        big = float(resistance.max(initial=0.0)) + 2.0 * float(through.max(initial=0.0))
        room = 8.0 * self.n * EPS * (float(self.comm.allreduce(big, op=MPI.MAX)) + spread)
        return float(self.comm.allreduce(float(energy.max(initial=-math.inf)), op=MPI.MAX)) + room

    def _swap(
        self, depth: int, values: np.ndarray, send: dict, receive: dict, tag: int
    ) -> dict[int, np.ndarray]:
        """One level's messages: ``values`` at ``send[q].at(depth)`` to each rank ``q`` that
        has any, and what ``receive[q].at(depth)`` says comes back."""
        requests, buffers, received = [], [], {}
        for q, link in receive.items():
            count = link.starts[depth + 1] - link.starts[depth]
            if count:
                received[q] = np.empty(count)
                requests.append(self.comm.Irecv(received[q], source=q, tag=tag))
        for q, link in send.items():
            at = link.at(depth)
            if at.size:
                buffers.append(np.ascontiguousarray(values[at]))
                requests.append(self.comm.Isend(buffers[-1], dest=q, tag=tag))
        if requests:
            waitall(self.comm, requests)
        return received

    def subtree_sums(self, q: np.ndarray) -> np.ndarray:
        """``s`` by position: the sum of ``q`` (this rank's rows) over each node's subtree,
        deepest level first (``SpanningTree.subtree_sums`` over the ranks)."""
        s = np.array(q, dtype=float)[self.order]
        starts, parent = self.starts, self.parent
        for depth in range(self.levels - 1, 0, -1):
            a, b, c = starts[depth], starts[depth + 1], starts[depth - 1]
            received = self._swap(depth, s, self.children, self.parents, TAG_UP)
            p = parent[a:b]
            local = p >= 0
            if np.any(local):
                s[c:a] += np.bincount(p[local] - c, weights=s[a:b][local], minlength=a - c)
            for r, values in received.items():
                np.add.at(s, self.parents[r].at(depth), values)
        return s

    def flow_norm(self, q: np.ndarray, slack: float = 0.0) -> float:
        """``SpanningTree.flow_norm`` over the ranks: the root of the tree flow's energy."""
        s = self.subtree_sums(q)
        edges = slice(self.roots_here, None)  # every node's edge to its parent
        with np.errstate(over="ignore", divide="ignore"):
            local = safe_norm((np.abs(s[edges]) + slack) / np.sqrt(self.weight[edges]))
        return _norm_over(self.comm, local)


def _parents(
    A: sp.csr_array, lo: int, hi: int, level: np.ndarray, halo_level: np.ndarray, halo: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each node's parent (its least-index neighbour one level up; -1 at the root) and the
    edge's weight, from the rows of ``A`` (position columns, sorted) in chunks of rows."""
    k = hi - lo
    parent = np.full(k, -1, dtype=np.int64)
    weight = np.zeros(k)
    indptr = A.indptr.astype(np.int64)
    for first in range(0, k, ROWS_CHUNK):
        last = min(k, first + ROWS_CHUNK)
        a, b = int(indptr[first]), int(indptr[last])
        which = np.repeat(np.arange(first, last), np.diff(indptr[first : last + 1]))
        c = A.indices[a:b].astype(np.int64)
        inside = (c >= lo) & (c < hi)
        other = np.empty(c.size, dtype=np.int64)
        other[inside] = level[c[inside] - lo]
        other[~inside] = halo_level[np.searchsorted(halo, c[~inside])]
        candidate = np.flatnonzero(other == level[which] - 1)
        row = which[candidate]
        first_of_row = np.concatenate([[True], row[1:] != row[:-1]]) if row.size else row
        chosen = candidate[first_of_row.astype(bool)]
        parent[which[chosen]] = c[chosen]
        weight[which[chosen]] = A.data[a + chosen]
    return parent, weight


def _exchange_arrays(
    comm: Any, outgoing: dict[int, np.ndarray], neighbours: list[int]
) -> dict[int, np.ndarray]:
    """int64 arrays to and from each neighbouring rank (their sizes first), by buffers."""
    sizes = {q: np.empty(1, dtype=np.int64) for q in neighbours}
    mine = {q: np.array([outgoing[q].size], dtype=np.int64) for q in neighbours}
    requests = [comm.Irecv(sizes[q], source=q, tag=TAG_PLAN) for q in neighbours]
    requests += [comm.Isend(mine[q], dest=q, tag=TAG_PLAN) for q in neighbours]
    waitall(comm, requests)
    incoming = {q: np.empty(int(sizes[q][0]), dtype=np.int64) for q in neighbours}
    requests = [comm.Irecv(incoming[q], source=q, tag=TAG_PLAN + 1) for q in neighbours]
    requests += [comm.Isend(outgoing[q], dest=q, tag=TAG_PLAN + 1) for q in neighbours]
    waitall(comm, requests)
    return incoming


def covers(problem: Any) -> bool:
    """Whether :func:`error_bound_over_ranks` bounds this problem (scalar states)."""
    return problem.dim == 1


def central(problem: Any) -> int:
    """The tree's root: a lattice's middle node (its shape's middle coordinates), else 0."""
    graph = getattr(problem, "lattice", None)
    if graph is None:
        return 0
    return int(np.ravel_multi_index(tuple(s // 2 for s in graph.shape), graph.shape))


def error_bound_over_ranks(
    comm: Any,
    problem: Any,
    rows: Any,
    L: sp.csr_array,
    part: Any,
    x: np.ndarray,
    *,
    iterations: int | None = None,
) -> ErrorBound:
    """``core.certify.error_bound`` of the estimate whose rows ``x`` this rank holds, over the
    ranks (module text): ``problem`` the rank's part (its pairs), ``rows`` its
    :class:`~relest_opt.parallel.mpi.Rows`, ``L`` their rows of ``L`` in local columns (own,
    then ``part``'s halo); ``iterations`` (the solver's) sets the step budget as the core's
    does (``max(MIN_STEPS, STEP_SHARE * iterations)``). Collective; every rank gets the same
    bound."""
    from mpi4py import MPI

    n, k, lo, hi = problem.n, part.size, part.lo, part.hi
    anchored = problem.anchored
    at = np.asarray(problem.layout.positions(problem.anchor_index)) if anchored else None
    fixed = np.zeros(k, dtype=bool)  # an anchored problem's equations are its free rows
    if anchored:
        fixed[at[(at >= lo) & (at < hi)] - lo] = True

    def total(v: float, op: Any = MPI.SUM) -> float:
        return float(comm.allreduce(float(v), op=op))

    def halo(v: np.ndarray) -> np.ndarray:
        return np.concatenate([v, _halo_values(comm, part, v, tag=TAG_HALO)])

    given = anchored and bool(np.any(problem.anchor_values))
    if not given and not total(float(np.any(rows.xt[~fixed])), MPI.MAX):  # x* is 0 in float64
        exact = total(float(np.any(rows.data[~fixed])), MPI.MAX) == 0.0
        if not exact:
            return ErrorBound(math.inf, math.inf, math.inf, CANCELLED)
        if anchored:
            same = total(float(np.max(np.abs(x), initial=0.0)), MPI.MAX) == 0.0
        else:
            same = total(float(x.min()), MPI.MIN) == total(float(x.max()), MPI.MAX)
        value = 0.0 if same else math.inf
        return ErrorBound(value, value, 0.0, "x~ = 0: x* is 0, exactly")
    mean = total(x.sum()) / n
    spread = total(np.max(np.abs(x - mean)), MPI.MAX) * (1.0 - 4.0 * EPS)
    root = at if anchored else central(problem)  # a forest rooted at the anchors (e_A = 0)
    tree = RankTree(comm, rows, part, problem.layout.bounds, n, root)
    if anchored:  # every node's path to its anchor bounds its resistance to them all
        weight = tree_weight(tree.resistance_max, n, True)
    else:
        largest = min(2.0 * tree.resistance_max, tree.gauge_resistance())
        weight = tree_weight(0.5 * largest, n, False)
    # the pairs in local columns (own rows, then the halo's)
    src, dst = problem.layout.positions(problem.src), problem.layout.positions(problem.dst)
    local_src, local_dst = _local(src, lo, hi, k, part.halo), _local(dst, lo, hi, k, part.halo)
    width = k + part.halo.size
    count = np.bincount(local_dst, minlength=width) + np.bincount(local_src, minlength=width)
    counted = (dst >= lo) & (dst < hi)  # each pair's energy once: on its dst's rank
    x_ext = halo(x)

    moved = np.zeros(k)  # how far x moved the anchors: their pull |L_FA| |e_A| (the core's)
    if anchored:
        mine = (at >= lo) & (at < hi)
        moved[at[mine] - lo] = np.abs(x[at[mine] - lo] - problem.anchor_values[mine])
    missed = total(float(moved.max(initial=0.0)), MPI.MAX)

    def residual_of(extended: bool) -> tuple[np.ndarray, np.ndarray, float]:
        incidence = incidence_of(local_src, local_dst, width) if extended else None
        residual, eta, parts = residual_sums(
            local_src, local_dst, problem.weights, problem.values, x_ext, width, count,
            incidence, counted,
        )  # fmt: skip
        flux = flux_round_off(_norm_over(comm, parts[0]), _norm_over(comm, parts[1]))
        residual, eta = residual[:k], eta[:k]
        if missed > 0.0:
            eta = eta - L @ halo(moved)  # on the free rows, |L_FA| |e_A| (L_FA <= 0)
        return np.where(fixed, 0.0, residual), np.where(fixed, 0.0, eta), flux

    def matvec(v: np.ndarray) -> np.ndarray:
        out = L @ halo(v)
        return np.where(fixed, 0.0, out) if anchored else out  # L_FF: v is 0 at the anchors

    def flow(q: np.ndarray) -> float:
        return tree.flow_norm(q, slack=n * EPS * total(np.sum(np.abs(q))))

    def centre(r: np.ndarray) -> np.ndarray:
        return r if anchored else r - total(r.sum()) / n

    def largest(d: np.ndarray) -> float:
        if anchored:  # no mean removed: e_A = 0
            return total(float(np.max(np.abs(d), initial=0.0)), MPI.MAX)
        return total(np.max(np.abs(d - total(d.sum()) / n)), MPI.MAX)

    space = Space(
        matvec=matvec,
        dot=lambda a, b: total(float(a @ b)),
        flow=flow,
        largest=largest,
        centre=centre,
        nonzero=lambda v: bool(total(float(np.any(v)), MPI.MAX)),
    )
    diagonal = L.diagonal()  # own rows' diagonal: L's first k columns are the own states
    inverse = np.where(fixed, 0.0, 1.0 / diagonal)  # Jacobi on the free rows
    row_count = total(float(np.diff(L.indptr).max() + 3), MPI.MAX)

    def parts(residual, eta, flux, d, loose):
        return round_off(
            residual, eta, flux, d, loose, rows=row_count, diagonal=diagonal, matvec=matvec,
            absolute_flow=lambda q: tree.flow_norm(np.abs(q)), weight=weight, n=n,
        )  # fmt: skip

    residual, eta, flux = residual_of(False)
    steps = max(MIN_STEPS, math.ceil(STEP_SHARE * (iterations or 0)))
    estimate, loose, d, taken = corrected(
        space, residual, weight, lambda v: inverse * v, steps, spread
    )
    loose, rounding = parts(residual, eta, flux, d, loose)
    if rounding_matters(estimate, loose, rounding, spread) and LONG_EPS < EPS:  # as the core
        residual, eta, flux = residual_of(True)
        loose = weight * flow(residual - matvec(d))
        loose, rounding = parts(residual, eta, flux, d, loose)
    tree_kind = "a breadth-first forest from the anchors" if anchored else "a breadth-first tree"
    source = f"Jacobi, over {comm.Get_size()} ranks ({tree_kind})"
    return verdict(estimate, missed, loose, rounding, spread, source, taken)


def certify_rows(comm: Any, problem: Any, local: tuple) -> ErrorBound:
    """:func:`error_bound_over_ranks` from what ``parallel.mpi``'s check holds:
    ``local = (rows, L, halo, x, iterations)``."""
    rows, L, part, x, iterations = local
    return error_bound_over_ranks(comm, problem, rows, L, part, x, iterations=iterations)


def _local(g: np.ndarray, lo: int, hi: int, k: int, halo: np.ndarray) -> np.ndarray:
    """Positions -> local columns: own ``g - lo``, else ``k +`` the place in ``halo``."""
    inside = (g >= lo) & (g < hi)
    out = np.where(inside, g - lo, 0).astype(np.int64)
    out[~inside] = k + np.searchsorted(halo, g[~inside])
    return out


__all__ = ["RankTree", "central", "certify_rows", "covers", "error_bound_over_ranks"]
