"""Where a result came from: machine, threads, package versions, commit; for every record and
report (benchopt and qpbenchmark record the same), and a checksum of the results a report
was made from."""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata as metadata
import json
import os
import platform
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

PACKAGES = (
    "relest-opt",
    "numpy",
    "scipy",
    "networkx",
    "cvxpy",
    "clarabel",
    "osqp",
    "casadi",
    "pyamg",
    "approx-chol",
    "apxchol",
    "gtsam",
    "pyceres",
    "g2opy",
    "numba",
)
THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
CHECKOUT = Path(__file__).resolve().parents[2]  # the repository, when installed from one


def machine_info() -> dict[str, object]:
    """Platform, CPU model, cores, memory, thread settings, load average, the git commit
    of the checkout the package runs from, and the versions of the packages results depend
    on (``"not installed"`` for the absent)."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": _cpu_model(),
        "cpus": os.cpu_count(),
        "memory_gib": _memory_gib(),
        "threads": {name: os.environ[name] for name in THREAD_VARIABLES if name in os.environ},
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "commit": git_commit(),
        "versions": versions,
    }


def describe_machine(info: Mapping[str, object], *, load: bool = True) -> str:
    """One line for terminal output and reports (``load=False``: without the load average,
    for a report that must come out the same twice)."""
    versions = info["versions"]
    assert isinstance(versions, dict)
    packages = ", ".join(f"{k} {v}" for k, v in versions.items() if v != "not installed")
    cpu = f"{info.get('cpu_model') or info['machine']}, " if "cpu_model" in info else ""
    memory = f", {info['memory_gib']:.0f} GiB" if info.get("memory_gib") else ""
    threads = info.get("threads")
    pinned = ""
    if isinstance(threads, dict):
        values = sorted(set(threads.values()))
        pinned = f", BLAS/OpenMP threads {'/'.join(values) if values else 'not pinned'}"
    average = info.get("load_average") if load else None
    load_text = f", load {average[0]:.2f}" if isinstance(average, list) and average else ""
    commit = f"; commit {info['commit']}" if info.get("commit") else ""
    return (
        f"{info['platform']}, {cpu}{info['cpus']} CPUs{memory}{pinned}{load_text}, Python "
        f"{info['python']}; {packages}{commit}"
    )


@functools.cache
def git_commit() -> str | None:
    """``HEAD`` of the checkout the package runs from (``+dirty`` when code outside
    ``reports/`` differs from it), or None when it is not a git checkout."""
    if not (CHECKOUT / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(CHECKOUT), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        changes = subprocess.run(
            ["git", "-C", str(CHECKOUT), "status", "--porcelain", "--", ".", ":!reports"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}+dirty" if changes else head


def results_checksum(rows: Iterable[Any]) -> str:
    """SHA-256 (first 16 hex digits) of the results, as canonical JSON in a stable order:
    a reader can check that a report was made from the records or rows they hold."""
    canonical = sorted(
        json.dumps(_plain(row), sort_keys=True, default=str, separators=(",", ":")) for row in rows
    )
    return hashlib.sha256("\n".join(canonical).encode()).hexdigest()[:16]


def _plain(row: Any) -> Any:
    as_dict = getattr(row, "as_dict", None)
    return as_dict() if callable(as_dict) else row


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float | None:
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None
    return round(pages * size / 2**30, 1)
