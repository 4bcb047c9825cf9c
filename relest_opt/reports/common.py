"""What the report writers share: figures (matplotlib's file-only Agg backend, imported on
first use) and the line that says which machines the records came from."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from relest_opt.core.environment import describe_machine
from relest_opt.core.record import Record


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def describe_machines(records: Iterable[Record]) -> str:
    """Each distinct machine the records ran on, one description each, ``; ``-separated."""
    seen: dict[str, None] = {}
    for record in records:
        if record.machine:
            seen[f"`{record.host}`: {describe_machine(record.machine)}"] = None
    return "; ".join(seen) or "not recorded"
