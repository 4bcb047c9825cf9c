"""What a problem derives once and keeps: the memo behind ``Problem.derived``.

A derived quantity is found by its key, and the core's keys are typed: a frozen dataclass of
the quantity's parameters (``spectral.SummaryKey(method, diameter)``,
``spectral.BoundsKey(rtol, seed, max_steps)``) or a member of an Enum
(``certify.CheckKey.TREE``), so that "any spectral summary known for this graph" is the
query ``known(SummaryKey)``, not a match on strings. A solver's own quantities may take any
hashable key.

Each quantity lives in one of four stores: of the problem or of its weighted graph alone
(``graph=True``: ``L``, its spectrum, its hop distances, which a vector problem's coordinates
share, :meth:`DerivedCache.sharing_graph`), and dropped by :meth:`DerivedCache.forget`
(benchmarks time each design of parameters anew) or kept (``keep=True``: the core's own
checks, which are never timed).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Any

# ``provider(key, compute)``: computes the quantity of ``key`` instead of ``compute()``
Provider = Callable[[Any, Callable[[], Any]], Any]


@dataclass
class _Stores:
    derived: dict[Hashable, Any] = field(default_factory=dict)  # dropped by forget
    kept: dict[Hashable, Any] = field(default_factory=dict)  # kept across forget


class DerivedCache:
    """The derived quantities of one problem (module text)."""

    def __init__(self) -> None:
        self._own = _Stores()
        self._graph = _Stores()
        self._providers: dict[type, Provider] = {}

    def sharing_graph(self) -> DerivedCache:
        """A fresh cache that shares this one's quantities of the graph alone (``graph=True``):
        a vector problem's coordinates have the same ``L``, so its spectrum and bounds are
        computed once for all of them. Providers are not shared."""
        cache = DerivedCache()
        cache._graph = self._graph
        return cache

    def get(
        self, key: Hashable, compute: Callable[[], Any], *, keep: bool = False, graph: bool = False
    ) -> Any:
        """The quantity of ``key``, computed by ``compute`` (or the provider of ``key``'s
        type, :meth:`provide`) on first use."""
        stores = self._graph if graph else self._own
        store = stores.kept if keep else stores.derived
        if key not in store:
            provider = self._providers.get(type(key))
            store[key] = compute() if provider is None else provider(key, compute)
        return store[key]

    def provide(self, kind: type, provider: Provider) -> None:
        """Compute the quantities whose key is of type ``kind`` as ``provider(key, compute)``
        instead of ``compute()``: an MPI rank, which holds only part of the problem, computes
        the spectrum over its ranks (``relest_opt.parallel.mpi``)."""
        self._providers[kind] = provider

    def known(self, *matches: Any) -> Any | None:
        """The first quantity held now whose key one of ``matches`` accepts: a key type (any
        key of that type: ``known(SummaryKey)``), a key (that one: ``known(CheckKey.TREE)``)
        or a predicate ``match(key) -> bool``. The kept stores are looked at first."""
        for store in (self._own.kept, self._graph.kept, self._own.derived, self._graph.derived):
            for key, value in store.items():
                if any(_accepts(match, key) for match in matches):
                    return value
        return None

    def forget(self) -> None:
        """Drop what is not kept (``keep=False``), of the problem and of its graph."""
        self._own.derived.clear()
        self._graph.derived.clear()


def _accepts(match: Any, key: Hashable) -> bool:
    if isinstance(match, type):
        return isinstance(key, match)
    if callable(match):
        return bool(match(key))
    return bool(key == match)
