"""Graph families as networkx graphs, each connected, on nodes ``0..n-1``.

Random families take a ``seed`` and are conditioned on being connected (re-drawn until they
are). Every family here has a spec name in :mod:`relest_opt.graphs.specs`.

Examples
--------
>>> from relest_opt import graphs
>>> graphs.ring(5).number_of_edges()
5
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import networkx as nx
import numpy as np
import scipy.sparse.linalg as spla

from relest_opt.core.errors import InvalidProblem
from relest_opt.core.graph import GraphIndex
from relest_opt.graphs import arrays
from relest_opt.graphs.arrays import check_count, expander_index, rgg_index

MAX_TRIES = 1000
MAX_EXPECTED_ISOLATED = 20.0


# ---------------------------------------------------------------------- deterministic
def ring(n: int) -> nx.Graph:
    """Cycle ``C_n`` (eq. 26's circulant adjacency), ``n >= 3``."""
    check_count("ring", "n", n, 3)
    return nx.cycle_graph(n)


def complete(n: int) -> nx.Graph:
    """Complete graph ``K_n``, ``n >= 2``."""
    check_count("complete", "n", n, 2)
    return nx.complete_graph(n)


def circulant(n: int, offsets: Sequence[int]) -> nx.Graph:
    """Circulant ``C_n(offsets)``: node ``i`` joined to ``i +- s (mod n)`` for each offset s."""
    check_count("circulant", "n", n, 3)
    offsets = tuple(int(s) for s in np.atleast_1d(offsets))
    bad = [s for s in offsets if not 1 <= s <= n // 2]
    if bad or not offsets:
        raise InvalidProblem(f"circulant offsets must lie in 1..{n // 2} for n={n}, got {offsets}")
    graph = nx.circulant_graph(n, offsets)
    _require_connected(graph, f"circulant C_{n}{offsets}", "include an offset coprime to n")
    return graph


def path(n: int) -> nx.Graph:
    """Path ``P_n`` on ``n >= 2`` nodes."""
    check_count("path", "n", n, 2)
    return nx.path_graph(n)


def star(n: int) -> nx.Graph:
    """Star on ``n >= 2`` nodes: node 0 joined to the other ``n - 1``."""
    check_count("star", "n", n, 2)
    return nx.star_graph(n - 1)


def grid(rows: int, cols: int | None = None) -> nx.Graph:
    """2-D grid of ``rows x cols`` nodes; node ``r * cols + c`` sits at ``(r, c)``.

    The position is kept as the node attribute ``pos``.
    """
    cols = rows if cols is None else cols
    check_count("grid", "rows", rows, 1)
    check_count("grid", "cols", cols, 1)
    if rows * cols < 2:
        raise InvalidProblem("grid needs at least two nodes")
    graph = nx.convert_node_labels_to_integers(
        nx.grid_2d_graph(rows, cols), ordering="sorted", label_attribute="pos"
    )
    return graph


def hypercube(dim: int) -> nx.Graph:
    """Hypercube ``Q_dim`` on ``2**dim`` nodes (bipartite, regular)."""
    check_count("hypercube", "dim", dim, 1)
    return nx.convert_node_labels_to_integers(nx.hypercube_graph(dim), ordering="sorted")


def complete_bipartite(a: int, b: int) -> nx.Graph:
    """Complete bipartite ``K_{a,b}``; nodes ``0..a-1`` on one side."""
    check_count("complete_bipartite", "a", a, 1)
    check_count("complete_bipartite", "b", b, 1)
    return nx.complete_bipartite_graph(a, b)


# ---------------------------------------------------------------------- random
def erdos_renyi(n: int, p: float, seed: int | None = 0) -> nx.Graph:
    """Erdos-Renyi ``G(n, p)`` conditioned on being connected (re-drawn until it is).

    Refused up front when a connected draw is hopeless: ``P(connected)`` is about
    ``exp(-n (1 - p)^(n - 1))`` (the expected number of isolated nodes in the exponent), so
    more than 20 expected isolated nodes means odds below 1e-8 per draw.
    """
    check_count("erdos_renyi", "n", n, 2)
    if not 0 < p <= 1:
        raise InvalidProblem(f"erdos_renyi p must lie in (0, 1], got {p}")
    threshold = math.log(n) / n
    isolated = n * math.exp((n - 1) * math.log1p(-p)) if p < 1 else 0.0
    fix = f"raise p towards the connectivity threshold log(n)/n = {threshold:.3g}"
    if isolated > MAX_EXPECTED_ISOLATED:
        raise InvalidProblem(
            f"G({n}, {p}) is almost never connected (about {isolated:.0f} isolated nodes "
            f"expected); {fix}"
        )
    return _first_connected(
        lambda rng_seed: nx.fast_gnp_random_graph(n, p, seed=rng_seed), seed, f"G({n}, {p})", fix
    )


def watts_strogatz(n: int, k: int, p: float, seed: int | None = 0) -> nx.Graph:
    """Watts-Strogatz small world: ring lattice of degree ``k`` with rewiring prob. ``p``."""
    check_count("watts_strogatz", "n", n, 3)
    if not (2 <= k < n and k % 2 == 0):
        raise InvalidProblem(f"watts_strogatz k must be even with 2 <= k < n, got k={k}")
    if not 0 <= p <= 1:
        raise InvalidProblem(f"watts_strogatz p must lie in [0, 1], got {p}")
    return _first_connected(
        lambda rng_seed: nx.watts_strogatz_graph(n, k, p, seed=rng_seed),
        seed,
        f"WS({n}, {k}, {p})",
        "lower p or raise k",
    )


def geometric(n: int, radius: float, seed: int | None = 0) -> nx.Graph:
    """Random geometric graph: ``n`` points uniform in the unit square, joined when closer than
    ``radius``; conditioned on being connected (connected with high probability once
    ``pi radius^2 n`` exceeds ``log n``). Node attribute ``pos`` holds the points."""
    check_count("geometric", "n", n, 2)
    if not 0 < radius <= math.sqrt(2):
        raise InvalidProblem(f"geometric radius must lie in (0, sqrt 2], got {radius}")
    return _first_connected(
        lambda rng_seed: nx.random_geometric_graph(n, radius, seed=rng_seed),
        seed,
        f"RGG({n}, {radius})",
        f"raise the radius (about {math.sqrt(math.log(n) / (math.pi * n)):.3g} is the "
        "connectivity threshold)",
    )


def random_regular(n: int, d: int, seed: int | None = 0) -> nx.Graph:
    """Uniform random ``d``-regular graph, conditioned on being connected."""
    _check_regular(n, d)
    return _first_connected(
        lambda rng_seed: nx.random_regular_graph(d, n, seed=rng_seed),
        seed,
        f"random {d}-regular on {n} nodes",
        "raise d",
    )


def ramanujan(n: int, d: int, seed: int | None = 0, max_tries: int = 200) -> nx.Graph:
    """A random ``d``-regular graph that satisfies the Ramanujan bound.

    Draws connected random ``d``-regular graphs from a generator seeded with ``seed`` and
    returns the first whose non-trivial adjacency eigenvalues (all but ``d``, and ``-d`` for
    a bipartite graph) satisfy ``|mu| <= 2 sqrt(d - 1)``. The graph attribute ``draws``
    says how many draws it took.
    """
    _check_regular(n, d)
    if d < 3:
        raise InvalidProblem("ramanujan graphs need degree d >= 3 (d = 2 is a ring)")
    bound = 2.0 * math.sqrt(d - 1)
    rng = np.random.default_rng(seed)
    for attempt in range(1, max_tries + 1):
        graph = random_regular(n, d, seed=int(rng.integers(2**31)))
        if nontrivial_adjacency_radius(graph) <= bound + 1e-9:
            graph.graph["draws"] = attempt
            return graph
    raise InvalidProblem(
        f"no Ramanujan {d}-regular graph on {n} nodes in {max_tries} draws from seed {seed}; "
        "raise max_tries or d"
    )


def expander(n: int, d: int, seed: int | None = 0) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.expander_index` as a networkx graph."""
    index = expander_index(n, d, seed)
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from(zip(index.edge_u.tolist(), index.edge_v.tolist(), strict=True))
    return graph


def rgg(n: int, deg: float | None = None, seed: int | None = 0) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.rgg_index` as a networkx graph."""
    return as_networkx(rgg_index(n, deg, seed))


def as_networkx(index: GraphIndex) -> nx.Graph:
    """A :class:`GraphIndex` as a networkx graph on ``0..n-1`` (``"weight"`` on every edge of
    a weighted one)."""
    graph = nx.Graph()
    graph.add_nodes_from(range(index.n))
    pairs = zip(index.edge_u.tolist(), index.edge_v.tolist(), strict=True)
    if index.weights is None:
        graph.add_edges_from(pairs)
    else:
        graph.add_weighted_edges_from(
            (u, v, w) for (u, v), w in zip(pairs, index.weights.tolist(), strict=True)
        )
    return graph


def grid3(a: int, b: int, c: int) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.grid3_index` as a networkx graph."""
    return as_networkx(arrays.grid3_index(a, b, c))


def wgrid(rows: int, cols: int, spread: float = 1e4, seed: int | None = 0) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.wgrid_index` as a networkx graph."""
    return as_networkx(arrays.wgrid_index(rows, cols, spread, seed))


def aniso(rows: int, cols: int, ratio: float = 1e3) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.aniso_index` as a networkx graph."""
    return as_networkx(arrays.aniso_index(rows, cols, ratio))


def ribbon(rows: int, cols: int) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.ribbon_index` as a networkx graph."""
    return as_networkx(arrays.ribbon_index(rows, cols))


def ba(n: int, m: int, seed: int | None = 0) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.ba_index` as a networkx graph."""
    return as_networkx(arrays.ba_index(n, m, seed))


def delaunay(n: int, seed: int | None = 0) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.delaunay_index` as a networkx graph."""
    return as_networkx(arrays.delaunay_index(n, seed))


def chimera(n: int, seed: int | None = 0) -> nx.Graph:
    """:func:`~relest_opt.graphs.arrays.chimera_index` as a networkx graph."""
    return as_networkx(arrays.chimera_index(n, seed))


def nontrivial_adjacency_radius(graph: nx.Graph) -> float:
    """Largest ``|mu|`` over adjacency eigenvalues other than ``d`` (and ``-d`` if bipartite)."""
    A = nx.to_scipy_sparse_array(graph, nodelist=sorted(graph), dtype=float, format="csr")
    d = float(A.sum(axis=1).max())
    n = A.shape[0]
    if n <= 2000:
        mu = np.linalg.eigvalsh(A.toarray())
    else:
        mu = np.concatenate(
            [
                spla.eigsh(A, k=3, which="LA", return_eigenvectors=False),
                spla.eigsh(A, k=3, which="SA", return_eigenvectors=False),
            ]
        )
    trivial = np.isclose(np.abs(mu), d, atol=1e-8)
    keep = ~(np.isclose(mu, d, atol=1e-8) | (trivial & nx.is_bipartite(graph)))
    return float(np.abs(mu[keep]).max())


# ---------------------------------------------------------------------- Cayley graphs
def cayley_cyclic(n: int, generators: Sequence[int]) -> nx.Graph:
    """Cayley graph of ``Z_n`` for the connection set ``S u -S`` (a circulant graph)."""
    check_count("cayley_cyclic", "n", n, 3)
    gens = {int(g) % n for g in np.atleast_1d(generators)} - {0}
    offsets = sorted({min(g, n - g) for g in gens})
    return circulant(n, offsets)


def cayley_dihedral(n: int, generators: Sequence[str]) -> nx.Graph:
    """Cayley graph of the dihedral group ``D_n`` (order ``2n``) for a generator set.

    Elements are ``r^k`` (node ``k``) and ``s r^k`` (node ``n + k``), with ``r^n = s^2 = 1``
    and ``r s = s r^-1``. A generator is written ``"r"``, ``"r3"`` (``r^3``), ``"s"``, or
    ``"s2"`` (``s r^2``, a reflection). Node ``g`` is joined to ``g h`` for each generator
    ``h`` and its inverse. Generators that are all reflections give a bipartite graph
    (rotations on one side, reflections on the other).
    """
    check_count("cayley_dihedral", "n", n, 2)
    elements = np.arange(2 * n)
    flip, turn = elements // n, elements % n
    rows, cols = [], []
    for text in generators:
        h_flip, h_turn = _dihedral_element(text, n)
        # (s^f r^k)(s^g r^j) = s^(f+g) r^((-1)^g k + j)
        sign = -1 if h_flip else 1
        new_flip = (flip + h_flip) % 2
        new_turn = (sign * turn + h_turn) % n
        rows.append(elements)
        cols.append(new_flip * n + new_turn)
    u, v = np.concatenate(rows), np.concatenate(cols)
    keep = u != v
    graph = nx.Graph()
    graph.add_nodes_from(range(2 * n))
    graph.add_edges_from(zip(u[keep].tolist(), v[keep].tolist(), strict=True))
    _require_connected(
        graph,
        f"Cayley graph of D_{n} with generators {list(generators)}",
        "choose generators that generate the whole group",
    )
    return graph


def _dihedral_element(text: str, n: int) -> tuple[int, int]:
    text = str(text).strip().lower()
    if text[:1] not in ("r", "s") or (text[1:] and not text[1:].isdigit()):
        raise InvalidProblem(
            f"dihedral generator {text!r} must be 'r', 'rK' (rotation r^K), 's' or 'sK' "
            "(reflection s r^K)"
        )
    power = int(text[1:]) if text[1:] else (1 if text[0] == "r" else 0)
    if text[0] == "r" and power % n == 0:
        raise InvalidProblem(f"dihedral generator {text!r} is the identity for n={n}")
    return (0 if text[0] == "r" else 1), power % n


# ---------------------------------------------------------------------- the paper's cases
def paper_regular8() -> nx.Graph:
    """An 8-node 3-regular graph that is neither circulant nor bipartite (paper Fig. 2a).

    The paper shows its graph only as a picture. This one has sigma = 1.167 > 1, so Sigma_0
    and Sigma_eta* differ (the paper contrasts this case with the 7-node one, where they
    coincide).
    """
    return nx.Graph(
        [
            (0, 2),
            (0, 3),
            (0, 4),
            (1, 3),
            (1, 5),
            (1, 7),
            (2, 5),
            (2, 6),
            (3, 6),
            (4, 6),
            (4, 7),
            (5, 7),
        ]
    )


def paper_bipartite5() -> nx.Graph:
    """A 5-node non-regular bipartite graph (paper Fig. 2b): a 4-cycle with a pendant node."""
    return nx.Graph([(0, 1), (1, 2), (2, 3), (3, 0), (3, 4)])


def paper_small_world7() -> nx.Graph:
    """A 7-node non-regular small-world graph (paper Fig. 2c): ``C_7`` plus four shortcuts.

    Chosen, as the paper's text requires, with sigma = 0.954 <= 1, so eta* = 0 and Sigma_eta*
    coincides with Sigma_0.
    """
    ring_edges = [(i, (i + 1) % 7) for i in range(7)]
    return nx.Graph([*ring_edges, (0, 4), (0, 5), (1, 3), (4, 6)])


def paper_cayley36() -> nx.Graph:
    """A bipartite 3-regular Cayley graph on 36 nodes (paper Table II, Gamma_36(3)).

    The dihedral group ``D_18`` with the three reflections ``s``, ``s r`` and ``s r^6`` as
    generators. The paper does not give its generators; these reproduce its printed diameter
    6, eta* = 0.0557, r_0 = 1 and r_eta* = 0.8885.
    """
    return cayley_dihedral(18, ["s", "s1", "s6"])


# ---------------------------------------------------------------------- helpers
def _check_regular(n: int, d: int) -> None:
    check_count("regular", "n", n, 3)
    check_count("regular", "d", d, 2)
    if d >= n or (n * d) % 2:
        raise InvalidProblem(f"no {d}-regular graph on {n} nodes: need d < n and n * d even")


def _require_connected(graph: nx.Graph, what: str, fix: str) -> None:
    if not nx.is_connected(graph):
        count = nx.number_connected_components(graph)
        raise InvalidProblem(f"{what} is disconnected ({count} components); {fix}")


def _first_connected(
    draw: Callable[[int], nx.Graph], seed: int | None, what: str, fix: str
) -> nx.Graph:
    rng = np.random.default_rng(seed)
    for _ in range(MAX_TRIES):
        graph = draw(int(rng.integers(2**31)))
        if nx.is_connected(graph):
            return graph
    raise InvalidProblem(f"{what} was disconnected in {MAX_TRIES} draws from seed {seed}; {fix}")
