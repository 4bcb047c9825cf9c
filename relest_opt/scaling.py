"""Build and solve time of solvers against graph size, each run isolated in its own process.

``relest-opt scaling`` runs every solver (or a chosen list; ``NAME:key=value`` selects
options, e.g. ``cvxpy-clarabel:formulation=sum_squares``) on one graph family at growing
sizes. Each run happens in a fresh process with a wall-clock and an address-space limit
(:func:`relest_opt.runner.run_isolated`, the machinery of ``relest-opt bench``), so
a solver that hangs, crashes or exhausts memory is recorded with the reason; a solver that
exceeds the time limit at one size is not run at larger ones, and the report says so.
Every run is checked: the core's status, the residual, and agreement with ``sparse-direct``
in a common gauge.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from relest_opt.environment import describe_machine, machine_info
from relest_opt.errors import InvalidProblem
from relest_opt.options import parse_assignments
from relest_opt.runner import Reference, Task, run_isolated

REFERENCE = "sparse-direct"
FAMILIES: dict[str, Callable[[int], str]] = {
    "grid": lambda n: f"grid:{round(math.sqrt(n))}:{round(math.sqrt(n))}",
    "regular": lambda n: f"regular:{n}:4:seed=0",
    "ring": lambda n: f"ring:{n}",
}


@dataclass(frozen=True)
class Run:
    """One solver on one graph, as measured in an isolated process."""

    solver: str
    family: str
    size: int
    n: int
    status: str
    build_time: float | None = None
    solve_time: float | None = None
    residual: float | None = None
    agree: bool | None = None
    iterations: int | None = None
    note: str = ""


def parse_solver(entry: str) -> tuple[str, dict[str, Any]]:
    """``"NAME"`` or ``"NAME:key=value,key=value"`` -> (name, options)."""
    name, _, rest = entry.partition(":")
    return name, parse_assignments([part for part in rest.split(",") if part])


def scaling(
    solvers: Sequence[str],
    family: str,
    sizes: Sequence[int],
    *,
    seed: int = 0,
    time_limit: float = 60.0,
    memory_limit_gib: float = 8.0,
    progress: Callable[[Run], None] | None = None,
) -> list[Run]:
    """Measure each solver at each size, smallest first (see the module docstring)."""
    if family not in FAMILIES:
        raise InvalidProblem(f"unknown family {family!r}; valid: {', '.join(FAMILIES)}")
    runs: list[Run] = []
    too_slow: dict[str, int] = {}
    for size in sorted(sizes):
        for entry in solvers:
            if entry in too_slow:
                run = Run(
                    entry,
                    family,
                    size,
                    size,
                    "skipped",
                    note=f"exceeded {time_limit:g} s at n={too_slow[entry]}",
                )
            else:
                run = _measure(entry, family, size, seed, time_limit, memory_limit_gib)
                if run.status == "timeout":
                    too_slow[entry] = size
            runs.append(run)
            if progress:
                progress(run)
    return runs


def _measure(
    entry: str, family: str, size: int, seed: int, time_limit: float, memory_gib: float
) -> Run:
    """One isolated run (:func:`relest_opt.runner.run_isolated`) as a row of the report."""
    name, options = parse_solver(entry)
    task = Task(
        sweep="scaling",
        family=family,
        size=size,
        graph=FAMILIES[family](size),
        seed=seed,
        label=entry,
        solver=name,
        options=options,
        references=(Reference(REFERENCE),),
        time_limit=time_limit,
        memory_limit_gib=memory_gib,
    )
    record = run_isolated(task)
    return Run(
        solver=entry,
        family=family,
        size=size,
        n=record["n"] or size,
        status=record["status"],
        build_time=record["build_time"],
        solve_time=record["solve_time"],
        residual=record["residual"],
        agree=record["agree"],
        iterations=record["iterations"],
        note=" ".join(str(record["note"]).split())[:160],
    )


def write_report(
    runs: Sequence[Run], out: Path, settings: Mapping[str, Any], command: str
) -> tuple[Path, Path]:
    """``scaling.csv`` (every run) and ``scaling.md`` (tables by family) under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out / "scaling.csv", out / "scaling.md"
    with csv_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(asdict(runs[0])))
        writer.writeheader()
        for run in runs:
            writer.writerow(asdict(run))
    md_path.write_text(_markdown(runs, settings, command))
    return csv_path, md_path


def _markdown(runs: Sequence[Run], settings: Mapping[str, Any], command: str) -> str:
    lines = [
        "# Solver scaling: build and solve time against graph size",
        "",
        f"Generated by `{command}`; do not edit by hand.",
        "",
        f"- machine: {describe_machine(machine_info())}",
        f"- settings: {', '.join(f'{k}={v}' for k, v in settings.items())}",
        "- each cell: build + solve seconds, then the core's status; `agree` is against "
        f"`{REFERENCE}` in a common gauge. Runs are isolated processes; `timeout` and "
        "`skipped` mean the solver is too slow to be useful at that size on this machine.",
        "",
    ]
    for family in dict.fromkeys(r.family for r in runs):
        subset = [r for r in runs if r.family == family]
        sizes = sorted({r.size for r in subset})
        solvers = list(dict.fromkeys(r.solver for r in subset))
        lines += [
            f"## {family}",
            "",
            "| solver | "
            + " | ".join(f"n={next(r.n for r in subset if r.size == s)}" for s in sizes)
            + " |",
            "|---" * (len(sizes) + 1) + "|",
        ]
        for solver in solvers:
            cells = [
                _cell(next(r for r in subset if r.solver == solver and r.size == s)) for s in sizes
            ]
            lines.append(f"| `{solver}` | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _cell(run: Run) -> str:
    if run.build_time is None:
        note = " ".join(run.note.replace("|", "/").split())  # one line, no table breaks
        return f"{run.status}" + (f" ({note})" if note else "")
    agree = {True: "", False: ", disagrees", None: ", unchecked (reference too slow)"}[run.agree]
    return (
        f"{run.build_time:.3g} + {run.solve_time:.3g} s, {run.status}{agree}, "
        f"res {run.residual:.0e}"
    )
