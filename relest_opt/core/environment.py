"""The machine and package versions a result came from, for every report."""

from __future__ import annotations

import importlib.metadata as metadata
import os
import platform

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
)


def machine_info() -> dict[str, object]:
    """Platform, CPU count and the versions of the packages results depend on."""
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
        "cpus": os.cpu_count(),
        "versions": versions,
    }


def describe_machine(info: dict[str, object]) -> str:
    """One line for terminal output."""
    versions = info["versions"]
    assert isinstance(versions, dict)
    packages = ", ".join(f"{k} {v}" for k, v in versions.items() if v != "not installed")
    return f"{info['platform']}, {info['cpus']} CPUs, Python {info['python']}; {packages}"
