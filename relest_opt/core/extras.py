"""Optional packages: a command that needs one that is missing says which, and the pip
command of the extra that brings it (``pyproject.toml``'s optional dependencies)."""

from __future__ import annotations

import importlib
from types import ModuleType

from relest_opt.core.errors import RelestError


class MissingExtra(RelestError):
    """An optional package the asked-for work needs is not installed."""


def need(module: str, extra: str, what: str) -> ModuleType:
    """``module`` imported, or :class:`MissingExtra` naming ``what`` needs it and
    ``pip install -e '.[extra]'``."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtra(
            f"{what} needs {module.split('.')[0]}, which is not installed: "
            f"pip install -e '.[{extra}]' (or pip install {module.split('.')[0]})"
        ) from None
