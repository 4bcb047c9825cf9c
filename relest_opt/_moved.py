"""Module paths from before the package was split into wings, kept importing.

``import relest_opt.topologies`` or ``from relest_opt.edges import index_from_spec`` still
work: importing an old path imports the module that now holds the code and puts that very
module under the old name too (so old paths cost nothing until they are used, and
``relest_opt.topologies is relest_opt.graphs``).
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
    "relest_opt.core.environment": "relest_opt.bench.environment",
    "relest_opt.core.solver": "relest_opt.core.interface",
    "relest_opt.environment": "relest_opt.bench.environment",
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
    "relest_opt.core.tables": "relest_opt.kit.tables",
    "relest_opt.tables": "relest_opt.kit.tables",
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
        # the import system returns what sys.modules holds after this: the module itself
        sys.modules[module.__name__] = importlib.import_module(MOVED[module.__name__])


def install() -> None:
    """Put the finder of old paths on ``sys.meta_path`` (once), after the real modules'."""
    if not any(isinstance(finder, _AliasFinder) for finder in sys.meta_path):
        sys.meta_path.append(_AliasFinder())
