"""Module paths from before the package was split into wings, kept importing.

``import relest_opt.topologies`` or ``from relest_opt.edges import index_from_spec`` still
work: an old path whose new module is loaded with the package is that module itself; any other
is an alias module that forwards every attribute to the module that now holds the code, loaded
on first use (so old paths cost nothing until they are used).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
from typing import Any

MOVED = {
    "relest_opt.acceleration": "relest_opt.kit.acceleration",
    "relest_opt.agreement": "relest_opt.core.agreement",
    "relest_opt.compare": "relest_opt.bench.compare",
    "relest_opt.consensus": "relest_opt.kit.consensus",
    "relest_opt.edges": "relest_opt.graphs",
    "relest_opt.environment": "relest_opt.core.environment",
    "relest_opt.errors": "relest_opt.core.errors",
    "relest_opt.estimators": "relest_opt.reports.estimators",
    "relest_opt.executors": "relest_opt.bench.executors",
    "relest_opt.iterative": "relest_opt.kit.laplacian",
    "relest_opt.linalg": "relest_opt.core.linalg",
    "relest_opt.noise": "relest_opt.core.noise",
    "relest_opt.options": "relest_opt.core.options",
    "relest_opt.plotting": "relest_opt.reports.common",
    "relest_opt.problem": "relest_opt.core.problem",
    "relest_opt.report": "relest_opt.reports.performance",
    "relest_opt.reproduce": "relest_opt.reports.paper",
    "relest_opt.runner": "relest_opt.bench.runner",
    "relest_opt.scaling": "relest_opt.reports.backends",
    "relest_opt.solver": "relest_opt.core.solve",
    "relest_opt.spectral": "relest_opt.core.spectral",
    "relest_opt.speed": "relest_opt.bench.speed",
    "relest_opt.store": "relest_opt.bench.store",
    "relest_opt.sweep": "relest_opt.bench.sweep",
    "relest_opt.tables": "relest_opt.core.tables",
    "relest_opt.testing": "relest_opt.kit.conformance",
    "relest_opt.topologies": "relest_opt.graphs",
}


class _AliasFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: Any) -> types.ModuleType | None:
        return None

    def exec_module(self, module: types.ModuleType) -> None:
        target = importlib.import_module(MOVED[module.__name__])
        module.__doc__ = f"Moved to {target.__name__}; this alias forwards to it."
        module.__getattr__ = lambda name: getattr(target, name)  # type: ignore[method-assign]
        module.__dir__ = lambda: dir(target)  # type: ignore[method-assign]


def install() -> None:
    """Old paths whose module is loaded already become that very module; the others get the
    forwarding finder on ``sys.meta_path`` (once)."""
    for old, new in MOVED.items():
        if new in sys.modules:
            sys.modules.setdefault(old, sys.modules[new])
    if not any(isinstance(finder, _AliasFinder) for finder in sys.meta_path):
        sys.meta_path.append(_AliasFinder())
