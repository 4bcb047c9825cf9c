"""Graph families: sizes, degrees and the properties the paper's cases need."""

import itertools

import networkx as nx
import numpy as np
import pytest

import relest_opt as ro
from relest_opt import topologies as topo


def _is_circulant(G: nx.Graph) -> bool:
    n = G.number_of_nodes()
    return any(
        nx.is_isomorphic(G, nx.circulant_graph(n, offsets))
        for r in range(1, n // 2 + 1)
        for offsets in itertools.combinations(range(1, n // 2 + 1), r)
        if nx.circulant_graph(n, offsets).number_of_edges() == G.number_of_edges()
    )


def test_deterministic_families_have_the_right_shape():
    assert topo.ring(9).number_of_edges() == 9
    assert topo.complete(7).number_of_edges() == 21
    assert topo.circulant(36, [1, 2]).number_of_edges() == 72
    assert topo.path(5).number_of_edges() == 4
    assert dict(topo.star(6).degree())[0] == 5
    grid = topo.grid(3, 4)
    assert grid.number_of_nodes() == 12 and grid.number_of_edges() == 17
    assert grid.nodes[5]["pos"] == (1, 1)
    assert topo.hypercube(4).number_of_nodes() == 16
    assert topo.complete_bipartite(2, 3).number_of_edges() == 6


def test_random_families_are_connected_seeded_and_regular_where_promised():
    a, b = topo.erdos_renyi(40, 0.1, seed=5), topo.erdos_renyi(40, 0.1, seed=5)
    assert nx.is_connected(a) and set(a.edges) == set(b.edges)
    assert set(a.edges) != set(topo.erdos_renyi(40, 0.1, seed=6).edges)
    ws = topo.watts_strogatz(30, 4, 0.2, seed=1)
    assert nx.is_connected(ws) and ws.number_of_edges() == 60
    reg = topo.random_regular(30, 3, seed=2)
    assert nx.is_connected(reg) and set(dict(reg.degree()).values()) == {3}


def test_ramanujan_satisfies_the_bound():
    G = topo.ramanujan(36, 3, seed=0)
    assert set(dict(G.degree()).values()) == {3}
    assert topo.nontrivial_adjacency_radius(G) <= 2 * 2**0.5 + 1e-9


def test_cayley_graphs():
    assert nx.is_isomorphic(topo.cayley_cyclic(12, [1, 11, 3]), topo.circulant(12, [1, 3]))
    reflections = topo.cayley_dihedral(18, ["s", "s1", "s6"])
    assert reflections.number_of_nodes() == 36
    assert set(dict(reflections.degree()).values()) == {3}
    assert nx.is_bipartite(reflections)
    mixed = topo.cayley_dihedral(5, ["r", "s"])  # rotation + reflection: the prism graph
    assert set(dict(mixed.degree()).values()) == {3}
    assert nx.is_isomorphic(mixed, nx.circular_ladder_graph(5))
    with pytest.raises(ro.InvalidProblem, match="disconnected"):
        topo.cayley_dihedral(6, ["r2"])


def test_paper_small_cases_fit_their_descriptions():
    regular8 = topo.paper_regular8()
    assert regular8.number_of_nodes() == 8
    assert len(set(dict(regular8.degree()).values())) == 1
    assert not nx.is_bipartite(regular8) and not _is_circulant(regular8)

    bipartite5 = topo.paper_bipartite5()
    assert bipartite5.number_of_nodes() == 5 and nx.is_bipartite(bipartite5)
    assert len(set(dict(bipartite5.degree()).values())) > 1

    small7 = topo.paper_small_world7()
    assert small7.number_of_nodes() == 7 and not nx.is_bipartite(small7)
    assert len(set(dict(small7.degree()).values())) > 1
    s = ro.spectral_summary(small7)
    assert s.sigma <= 1 and s.eta_star == 0  # Sigma_eta* coincides with Sigma_0, as in Fig. 2c
    assert ro.spectral_summary(regular8).sigma > 1


def test_spec_strings():
    assert topo.from_spec("ring:36").number_of_nodes() == 36
    assert topo.from_spec("circulant:36:1,2").number_of_edges() == 72
    er = topo.from_spec("er:36:0.2:seed=3")
    assert set(er.edges) == set(topo.erdos_renyi(36, 0.2, seed=3).edges)
    assert er.graph["spec"] == "er:36:0.2:seed=3"
    assert topo.from_spec("cayley-dihedral:18:s,s1,s6").number_of_edges() == 54
    assert topo.from_spec("grid:4:5").number_of_nodes() == 20
    for family in topo.FAMILIES:
        assert topo.spec_usage(family).startswith(family)


def test_rgg_is_connected_at_the_connectivity_scale_with_or_without_networkx():
    index = topo.index_from_spec("rgg:2000:seed=4")
    graph = topo.from_spec("rgg:2000:seed=4")
    assert index.m == graph.number_of_edges() and nx.is_connected(graph)
    degree = 2 * index.m / index.n
    expected = 2 * np.log(2000)  # 2 log n, less near the border of the square
    assert 0.6 * expected < degree < 1.2 * expected
    assert topo.index_from_spec("rgg:2000:seed=5").m != index.m
