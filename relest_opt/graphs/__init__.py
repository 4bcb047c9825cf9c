"""Graph families: networkx builders, index-array builders for 10^6 nodes, and spec strings.

``relest_opt.graphs`` (``relest_opt.topologies``, the first version's name, still imports it)
holds every family as a function returning a connected ``networkx.Graph``
(:mod:`~relest_opt.graphs.families`), the array builders that skip networkx at scale
(:mod:`~relest_opt.graphs.arrays`), and the one registry of spec names that the command
line and the sweep definitions read (:mod:`~relest_opt.graphs.specs`). To add a family:
write its builder in ``families.py`` (and an array builder in ``arrays.py`` if it must
scale), then name it in ``specs.FAMILIES``.

>>> import relest_opt as ro
>>> ro.graphs.ring(5).number_of_edges()
5
"""

from relest_opt.core.graph import GraphIndex
from relest_opt.graphs.arrays import expander_index, grid_index, rgg_index, ring_index
from relest_opt.graphs.families import (
    cayley_cyclic,
    cayley_dihedral,
    circulant,
    complete,
    complete_bipartite,
    erdos_renyi,
    expander,
    geometric,
    grid,
    hypercube,
    nontrivial_adjacency_radius,
    paper_bipartite5,
    paper_cayley36,
    paper_regular8,
    paper_small_world7,
    path,
    ramanujan,
    random_regular,
    rgg,
    ring,
    star,
    watts_strogatz,
)
from relest_opt.graphs.specs import (
    FAMILIES,
    Family,
    from_spec,
    index_from_spec,
    parse_spec,
    spec_usage,
)

__all__ = [
    "FAMILIES",
    "Family",
    "GraphIndex",
    "cayley_cyclic",
    "cayley_dihedral",
    "circulant",
    "complete",
    "complete_bipartite",
    "erdos_renyi",
    "expander",
    "expander_index",
    "from_spec",
    "geometric",
    "grid",
    "grid_index",
    "hypercube",
    "index_from_spec",
    "nontrivial_adjacency_radius",
    "paper_bipartite5",
    "paper_cayley36",
    "paper_regular8",
    "paper_small_world7",
    "parse_spec",
    "path",
    "ramanujan",
    "random_regular",
    "rgg",
    "rgg_index",
    "ring",
    "ring_index",
    "spec_usage",
    "star",
    "watts_strogatz",
]
