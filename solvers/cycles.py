"""``cycle-tls``: robust estimation from the structure of the graph (issue 32): cycle-consistent
growth of an inlier set, then truncated least squares.

Generic robust losses (``irls``, ``gnc``) judge each measurement by its own residual. The
graph says more: a cycle's measurements sum to noise when they are good, and the two
directions of an edge form the shortest cycle, a 2-cycle, whose sum ``x~_ij + x~_ji`` is noise
whatever the states. The method uses the cycles in the spirit of cycle-edge message passing
(CEMP: Lerman and Shi, "Robust group synchronization via cycle-edge message passing", FoCM
2022) and TranSync's truncated least squares (Huang, Liang, Bajaj and Huang, NeurIPS 2017),
as a consensus growth (pairwise consistency, as PCM's maximisation: Mangelson et al., ICRA
2018):

1. **Seeds.** The measurements of an edge whose two directions agree within the scale
   (``|x~_ij + x~_ji| <= c sqrt(1/w_ij + 1/w_ji)``, whitened) are trusted; their graph is
   solved by least squares, component by component (the others at weight ``1e-12``).
2. **Trim.** A trusted measurement whose residual exceeds ``c`` is distrusted and the frames
   solved again (two gross errors that happen to agree, about 0.1% of the edges at 20%
   outliers, are caught by the cycles through them), until none does.
3. **Merge.** Every measurement between two components proposes an offset between their
   frames; the offsets a pair of components receives are sorted and each is scored by its
   support, the proposals within ``sqrt(2) c`` of it (good measurements agree, gross errors
   scatter). A pair whose best offset has support at least ``support`` (first 3, then 2) and
   more than any distinct offset is merged; of competing merges, a maximum-support spanning
   forest of the component graph is taken in each round. Components that cannot be placed
   are dissolved into nodes once and tried again.
4. **Truncated least squares**: IRLS at the TLS loss from that estimate until stationary (the
   core's robust status rule), then steps 2-4 once more from the TLS inlier set with its
   bridges cut (an appendage hanging on one edge whose two measurements are both gross
   errors that agree is re-placed by the support of its other measurements), kept when its
   TLS cost is not higher.
5. **Against GNC** (``against_gnc``, default on): ``gnc``'s TLS answer is computed too, and
   the one of lower TLS cost returned (where the seeds do not percolate, 30% outliers on a
   grid, the growth places whole regions wrongly and GNC's local optimum is the better one).

Every step is vectorised over the measurements (``numpy``/``scipy.sparse``: sorting, grouping,
connected components, spanning forests, a randomised XOR test for bridges); each least-squares
solve is the ``inner`` solver's, as in ``irls``. Without measurements in both directions there
are no seeds, and the method starts from ``gnc``'s graduated TLS estimate instead.

**Certificate.** What the core certifies is the TLS stationary point (a local minimum when no
residual sits at the threshold), as for ``gnc``; the global TLS optimum is **not certified**
(``info["global"]`` says so, with the number of components the merge could not place by
support: measurements no estimator can identify, e.g. a bridge whose two measurements
disagree).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
from relest_opt.solvers.robust import GNC, INNER_OPTIONS, KIT_OPTIONS, Reweighted
from scipy.sparse.csgraph import (
    breadth_first_order,
    connected_components,
    dijkstra,
    minimum_spanning_tree,
)

from relest_opt import Outcome, Problem, options
from relest_opt.core.robust import ROBUST_TOL, Loss, loss_options, robust_cost

SUPPORT_START = 3  # the support a merge needs first; then SUPPORT_LAST
AGREE = float(np.sqrt(2.0))  # two proposals agree within AGREE * c (two noise draws)
TRIM_ROUNDS = 20


class CycleTLS(Reweighted):
    name = "cycle-tls"
    summary = "cycle-consistent inlier growth (2-cycles, supported merges), then TLS (issue 32)"
    accepts_anchors = False
    conformance_options: ClassVar[Mapping[str, Any]] = KIT_OPTIONS
    schema: ClassVar[Mapping[str, Any]] = {
        **loss_options("tls", ("tls",)),
        **INNER_OPTIONS,
        "support": options.Count(2, "least support of a merge (agreeing proposals)", low=1),
        "rounds": options.Count(200, "merge and trim rounds at most", low=1),
        "against_gnc": options.Flag(
            True, "also run gnc (TLS) and keep whichever answer has the lower TLS cost"
        ),
        "max_iter": options.Count(1000, "reweighted solves at most", low=1),
        "tol": ROBUST_TOL,
    }

    def run(self, problem: Problem, model: Any, options: Mapping[str, Any]) -> Outcome:
        loss = Loss(options["loss"], float(options["scale"]))
        seeds = agreeing_pairs(problem, loss.scale)
        history: list[float] = []
        stats: dict[str, Any] = {"seeds": int(seeds.sum())}
        if not seeds.any():  # no 2-cycles: graduated TLS is the start
            gnc = {**options, "mu_step": 1.4}
            x = np.asarray(GNC().run(problem, None, gnc).x, dtype=float)
            stats["start"] = "gnc (no edge measured in both directions)"
        else:
            x, stats["unplaced"] = self.grow(problem, loss.scale, seeds, options, bridges=False)
            stats["start"] = "cycle-consistent growth"
        budget = options["max_iter"]
        x, steps, stationary = self.polish(problem, loss, x, budget, options, history)
        solves = steps
        if seeds.any():  # once more from the TLS inliers, their bridges cut
            inliers = np.abs(problem.residuals(x)) <= loss.scale
            y, unplaced = self.grow(problem, loss.scale, inliers, options, bridges=True)
            y, more, fine = self.polish(problem, loss, y, budget, options, history)
            solves += more
            if fine and robust_cost(problem, y, loss) <= robust_cost(problem, x, loss):
                x, stationary, stats["unplaced"] = y, fine, unplaced
            if options["against_gnc"]:  # GNC's answer where its TLS cost is lower
                gnc = GNC().run(problem, None, {**options, "mu_step": 1.4})
                ours, theirs = robust_cost(problem, x, loss), robust_cost(problem, gnc.x, loss)
                stats["gnc_cost"], stats["growth_cost"] = theirs, ours
                if gnc.claimed_converged and theirs < ours:
                    x, stationary = np.asarray(gnc.x, dtype=float), True
                    stats["start"] = "gnc (its TLS cost was lower than the growth's)"
                solves += gnc.iterations or 0
        stats["global"] = (
            "not certified: the TLS optimum is certified local only (no global bound); "
            f"{stats.get('unplaced', 0)} component(s) of the inlier graph were placed without "
            "support (their measurements disagree and no cycle decides: not identifiable)"
        )
        return self.outcome(problem, loss, x, solves, stationary, options, history, **stats)

    def grow(
        self,
        problem: Problem,
        c: float,
        trusted: np.ndarray,
        options: Mapping[str, Any],
        bridges: bool,
    ) -> tuple[np.ndarray, int]:
        """Steps 2-3 of the module text from the ``trusted`` measurements: the estimate
        and the number of components left unplaced."""
        trusted = trusted.copy()
        if bridges:
            trusted &= ~on_bridges(problem, trusted)
        dissolved = np.zeros(problem.n, dtype=bool)
        need = max(SUPPORT_START, options["support"])
        x = self.frames(problem, trusted, options)
        comp = np.zeros(problem.n, dtype=np.int64)
        for _ in range(options["rounds"]):
            for _ in range(TRIM_ROUNDS):
                out = trusted & (np.abs(problem.residuals(x)) > c)
                if not out.any():
                    break
                trusted &= ~out
                x = self.frames(problem, trusted, options)
            comp = components(problem, trusted)
            chosen = supported_merges(problem, x, comp, c, need)
            if chosen is None:  # one component
                return x, 0
            if chosen.any():
                trusted[chosen] = True
                x = self.frames(problem, trusted, options)
                continue
            if need > options["support"]:
                need -= 1
                continue
            sizes = np.bincount(comp)
            stuck = (comp != np.argmax(sizes)) & ~dissolved
            inside = trusted & stuck[problem.src] & (comp[problem.src] == comp[problem.dst])
            if not inside.any():
                break
            trusted &= ~inside
            dissolved |= stuck
            need = max(SUPPORT_START, options["support"])
            x = self.frames(problem, trusted, options)
        return x, int(comp.max())

    def frames(self, problem: Problem, trusted: np.ndarray, options: Mapping[str, Any]) -> Any:
        """Least squares of the trusted measurements (the others at the floor weight): each
        component's relative states, their offsets left to the untrusted measurements."""
        weights = trusted.astype(float) if trusted.any() else np.ones(trusted.size)
        return self.weighted_solve(problem, weights, None, options)


def agreeing_pairs(problem: Problem, c: float) -> np.ndarray:
    """The measurements of the edges measured exactly twice whose two measurements agree
    within ``c`` (whitened: the sum over ``sqrt(1/w_a + 1/w_b)``): a 2-cycle of noise."""
    edge = problem.edge_of_measurement
    order = np.argsort(edge, kind="stable")
    counts = np.bincount(edge, minlength=problem.m)
    starts = np.cumsum(counts) - counts
    two = np.flatnonzero(counts == 2)
    a, b = order[starts[two]], order[starts[two] + 1]
    sign = np.where(problem.src[a] == problem.dst[b], 1.0, -1.0)  # opposite: sum; parallel
    w = problem.weights
    gap = np.abs(problem.values[a] + sign * problem.values[b]) / np.sqrt(1 / w[a] + 1 / w[b])
    seeds = np.zeros(problem.n_measurements, dtype=bool)
    seeds[a[gap <= c]] = True
    seeds[b[gap <= c]] = True
    return seeds


def components(problem: Problem, kept: np.ndarray) -> np.ndarray:
    """Component labels of the nodes in the graph of the ``kept`` measurements."""
    n = problem.n
    graph = sp.coo_array(
        (np.ones(int(kept.sum())), (problem.src[kept], problem.dst[kept])), shape=(n, n)
    )
    return connected_components(graph, directed=False)[1].astype(np.int64)


def supported_merges(
    problem: Problem, x: np.ndarray, comp: np.ndarray, c: float, need: int
) -> np.ndarray | None:
    """The measurements to trust: the supporters of the merges chosen this round (module
    text, step 3); None when there is one component."""
    src, dst = problem.src, problem.dst
    a, b = comp[src], comp[dst]
    cross = np.flatnonzero(a != b)
    if cross.size == 0:
        return None
    shift = problem.values[cross] - (x[dst[cross]] - x[src[cross]])  # of comp(dst) vs comp(src)
    lo, hi = np.minimum(a[cross], b[cross]), np.maximum(a[cross], b[cross])
    shift = np.where(a[cross] > b[cross], -shift, shift)  # of the higher label's frame
    unit = float(np.median(c / np.sqrt(problem.weights[cross])))
    d = np.clip(shift / unit, -1e6, 1e6)
    count = int(comp.max()) + 1
    keys, group = np.unique(lo * count + hi, return_inverse=True)
    span = 2e6 + 4 * AGREE
    code = group * span + d
    ordered = np.sort(code)
    support = np.searchsorted(ordered, code + AGREE, "right") - np.searchsorted(
        ordered, code - AGREE, "left"
    )
    rank = np.lexsort((-support, group))  # per group, the best supported proposal first
    first = rank[np.r_[True, group[rank][1:] != group[rank][:-1]]]
    best = np.zeros(keys.size)
    best[group[first]] = support[first]
    centre = np.zeros(keys.size)
    centre[group[first]] = d[first]
    far = np.abs(d - centre[group]) > 2 * AGREE
    second = np.zeros(keys.size)
    np.maximum.at(second, group[far], support[far])
    good = np.flatnonzero((best >= need) & (best > second))
    if good.size == 0:
        return np.zeros(problem.n_measurements, dtype=bool)
    u, v = keys[good] // count, keys[good] % count
    cost = 1.0 / best[good] + 1e-9 * np.arange(good.size) / good.size  # ties: first group
    forest = minimum_spanning_tree(sp.coo_array((cost, (u, v)), shape=(count, count)).tocsr())
    forest = forest.tocoo()
    picked = np.isin(
        keys, np.minimum(forest.row, forest.col) * count + np.maximum(forest.row, forest.col)
    )
    picked[np.setdiff1d(np.arange(keys.size), good)] = False
    supporters = picked[group] & (np.abs(d - centre[group]) <= AGREE)
    chosen = np.zeros(problem.n_measurements, dtype=bool)
    chosen[cross[supporters]] = True
    return chosen


def on_bridges(problem: Problem, kept: np.ndarray) -> np.ndarray:
    """The ``kept`` measurements whose edge is a bridge of the graph of the kept edges (each
    edge once, whatever its measurements): a randomised test (a random 63-bit label per
    non-tree edge of a breadth-first forest, XOR-summed over subtrees: a tree edge is a bridge
    when its subtree's sum is 0; a false "bridge" has probability 2^-63 per edge)."""
    edge = problem.edge_of_measurement
    edges = np.unique(edge[kept])
    if edges.size == 0:
        return np.zeros_like(kept)
    bridge = bridge_edges(
        problem.n, problem.structure.edge_u[edges], problem.structure.edge_v[edges]
    )
    flag = np.zeros(problem.m, dtype=bool)
    flag[edges[bridge]] = True
    return kept & flag[edge]


def bridge_edges(n: int, u: np.ndarray, v: np.ndarray, seed: int = 0) -> np.ndarray:
    """Whether each edge ``u[k] - v[k]`` (no repeats) is a bridge (:func:`on_bridges`)."""
    m = u.size
    labels = connected_components(sp.coo_array((np.ones(m), (u, v)), shape=(n, n)), directed=False)[
        1
    ]
    roots = np.unique(labels, return_index=True)[1]  # a virtual root n joins the components
    uu, vv = np.concatenate([u, np.full(roots.size, n)]), np.concatenate([v, roots])
    graph = sp.coo_array((np.ones(uu.size), (uu, vv)), shape=(n + 1, n + 1)).tocsr()
    graph = graph + graph.T
    _, parent = breadth_first_order(graph, n, directed=False, return_predecessors=True)
    depth = dijkstra(graph, indices=n, unweighted=True).astype(np.int64)
    tree = (parent[u] == v) | (parent[v] == u)
    child = np.where(parent[u] == v, u, v)
    in_tree = np.flatnonzero(tree)
    tree_edge = np.zeros(m, dtype=bool)
    tree_edge[in_tree[np.unique(child[in_tree], return_index=True)[1]]] = True
    label = np.random.default_rng(seed).integers(1, 2**63 - 1, size=m, dtype=np.int64)
    total = np.zeros(n + 1, dtype=np.int64)
    other = ~tree_edge
    np.bitwise_xor.at(total, u[other], label[other])
    np.bitwise_xor.at(total, v[other], label[other])
    by_depth = np.argsort(-depth[:n], kind="stable")
    levels = depth[by_depth]
    cuts = np.flatnonzero(np.r_[True, levels[1:] != levels[:-1], True])
    for start, stop in itertools.pairwise(cuts):
        nodes = by_depth[start:stop]
        if levels[start] > 0:
            np.bitwise_xor.at(total, parent[nodes], total[nodes])
    bridge = np.zeros(m, dtype=bool)
    bridge[tree_edge] = total[child[tree_edge]] == 0
    return bridge
