"""Graph spec strings and the one registry of graph families.

A spec names a family and its arguments, ``family:arg:arg:key=value``: ``ring:36``,
``circulant:36:1,2``, ``er:36:0.2:seed=3``, ``grid:10:20``, ``paper-bipartite5``. Arguments
are positional in the order of the family's function; lists are written ``1,2``.
:func:`from_spec` builds the networkx graph, :func:`index_from_spec` the index arrays
(skipping networkx for the families that have an array builder: ``ring``, ``grid``,
``expander``, ``rgg`` and the hard families ``grid3``, ``wgrid``, ``aniso``, ``ribbon``,
``ba``, ``delaunay``, ``chimera``, all of which build at 10^6 nodes in seconds), and both read
the spec with the same :func:`parse_spec`.

Examples
--------
>>> from relest_opt import graphs
>>> graphs.from_spec("circulant:36:1,2").number_of_edges()
72
>>> graphs.index_from_spec("grid:100:100").m
19800
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import networkx as nx

from relest_opt.core.errors import InvalidProblem
from relest_opt.core.graph import GraphIndex
from relest_opt.graphs import arrays, families


@dataclass(frozen=True)
class Family:
    """A named family: its networkx builder and, where one exists, its index-array builder
    (same arguments, same graph node for node)."""

    build: Callable[..., nx.Graph]
    build_index: Callable[..., GraphIndex] | None = None


FAMILIES: dict[str, Family] = {
    "ring": Family(families.ring, arrays.ring_index),
    "complete": Family(families.complete),
    "circulant": Family(families.circulant),
    "path": Family(families.path),
    "star": Family(families.star),
    "grid": Family(families.grid, arrays.grid_index),
    "hypercube": Family(families.hypercube),
    "bipartite": Family(families.complete_bipartite),
    "er": Family(families.erdos_renyi),
    "ws": Family(families.watts_strogatz),
    "regular": Family(families.random_regular),
    "geometric": Family(families.geometric),
    "rgg": Family(families.rgg, arrays.rgg_index),
    "expander": Family(families.expander, arrays.expander_index),
    "grid3": Family(families.grid3, arrays.grid3_index),
    "wgrid": Family(families.wgrid, arrays.wgrid_index),
    "aniso": Family(families.aniso, arrays.aniso_index),
    "ribbon": Family(families.ribbon, arrays.ribbon_index),
    "ba": Family(families.ba, arrays.ba_index),
    "delaunay": Family(families.delaunay, arrays.delaunay_index),
    "chimera": Family(families.chimera, arrays.chimera_index),
    "ramanujan": Family(families.ramanujan),
    "cayley-cyclic": Family(families.cayley_cyclic),
    "cayley-dihedral": Family(families.cayley_dihedral),
    "paper-regular8": Family(families.paper_regular8),
    "paper-bipartite5": Family(families.paper_bipartite5),
    "paper-small-world7": Family(families.paper_small_world7),
    "paper-cayley36": Family(families.paper_cayley36),
}


def spec_usage(family: str) -> str:
    """``family:ARG:ARG[:key=value]`` form of one family, from its signature."""
    params = inspect.signature(FAMILIES[family].build).parameters.values()
    parts = [family]
    for param in params:
        name = param.name.upper()
        parts.append(f"[{param.name}=...]" if param.default is not param.empty else name)
    return ":".join(parts)


def from_spec(spec: str) -> nx.Graph:
    """The networkx graph of a spec string (module docstring); ``graph.graph["spec"]`` keeps
    the spec."""
    family, args, kwargs = parse_spec(spec)
    graph = _built(spec, family, FAMILIES[family].build, args, kwargs)
    graph.graph["spec"] = spec.strip()
    return graph


def index_from_spec(spec: str) -> GraphIndex:
    """The graph of a spec string as a :class:`~relest_opt.core.graph.GraphIndex`, built
    straight as index arrays where the family has an array builder."""
    family, args, kwargs = parse_spec(spec)
    builder = FAMILIES[family].build_index
    if builder is not None:
        return _built(spec, family, builder, args, kwargs)
    return GraphIndex.from_networkx(_built(spec, family, FAMILIES[family].build, args, kwargs))


def _built(spec: str, family: str, builder: Callable[..., Any], args: list, kwargs: dict) -> Any:
    """``builder(*args, **kwargs)``, an argument of the wrong kind refused in the spec's terms
    (a builder checks ranges itself; a string where a number belongs fails inside networkx or
    numpy)."""
    try:
        return builder(*args, **kwargs)
    except InvalidProblem:
        raise
    except (TypeError, ValueError) as exc:
        raise InvalidProblem(
            f"graph spec {spec!r}: an argument has the wrong type ({exc}); write it as "
            f"{spec_usage(family)}"
        ) from None


def parse_spec(spec: str) -> tuple[str, list[Any], dict[str, Any]]:
    """``"family:arg:key=value"`` -> ``(family, args, kwargs)``, checked against the family."""
    if not isinstance(spec, str) or not spec.strip():
        raise InvalidProblem("empty graph spec; write e.g. 'ring:36' or 'er:36:0.2:seed=3'")
    family, *tokens = spec.strip().split(":")
    if family not in FAMILIES:
        raise InvalidProblem(
            f"unknown graph family {family!r} in {spec!r}; valid families: " + ", ".join(FAMILIES)
        )
    args, kwargs = [], {}
    for token in tokens:
        key, eq, value = token.partition("=")
        if eq:
            kwargs[key.strip()] = _parse_token(value)
        else:
            args.append(_parse_token(token))
    try:
        inspect.signature(FAMILIES[family].build).bind(*args, **kwargs)
    except TypeError as exc:
        raise InvalidProblem(
            f"graph spec {spec!r} does not fit {spec_usage(family)} ({exc})"
        ) from None
    return family, args, kwargs


def parse_options(text: str) -> dict[str, Any]:
    """``"key=value:key=value"`` -> ``{key: value}``, values read as in a spec."""
    options = {}
    for token in filter(None, text.split(":")):
        key, eq, value = token.partition("=")
        if not eq or not key.strip():
            raise InvalidProblem(f"expected key=value, got {token!r}")
        options[key.strip()] = _parse_token(value)
    return options


def _parse_token(token: str) -> int | float | str | tuple[int | float | str, ...]:
    token = token.strip()
    if "," in token:
        return tuple(_parse_scalar(part) for part in token.split(",") if part.strip())
    return _parse_scalar(token)


def _parse_scalar(token: str) -> int | float | str:
    token = token.strip()
    for kind in (int, float):
        try:
            return kind(token)
        except ValueError:
            continue
    if token.lower() == "none":
        return None  # type: ignore[return-value]
    return token
