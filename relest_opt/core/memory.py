"""How much memory this machine has, and what a solver says it needs: a problem a method
cannot hold is refused before any work (:func:`check_solver_memory`), not killed by the
kernel after minutes of building."""

from __future__ import annotations

import os
from typing import Any

from relest_opt.core.errors import InvalidProblem

GIB = 2**30
MEMORY_FRACTION = 0.5  # a method may plan on at most this share of the memory available


def machine_memory() -> int | None:
    """This machine's physical memory, bytes (None where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def available_memory() -> int | None:
    """Bytes of memory available now (Linux's ``MemAvailable``), else physical memory."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return machine_memory()


def check_solver_memory(solver: Any, nodes: int, edges: int) -> None:
    """Refuse (:class:`InvalidProblem`) a problem of ``nodes`` and ``edges`` on which
    ``solver`` needs more than :data:`MEMORY_FRACTION` of the memory available
    (``Solver.memory_needed``; nothing to check where it does not say)."""
    need = solver.memory_needed(nodes, edges)
    have = available_memory()
    if need is None or not have or need <= MEMORY_FRACTION * have:
        return
    raise InvalidProblem(
        f"solver {solver.name!r} on {nodes} nodes needs about {need / GIB:.1f} GiB, more "
        f"than half of the {have / GIB:.1f} GiB available; use a smaller problem or a "
        "solver that needs less memory (sparse-direct, cg or auto give the same estimate)"
    )
