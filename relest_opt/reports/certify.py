"""``reports/certify/``: how close the core proves ``converged`` to be, and what the proof
costs (``relest-opt certify``).

The runs come from the sweep definition ``certify`` (``benchmarks/sweeps/certify.toml``): the
measurement ``certificate`` of :mod:`relest_opt.bench.measures.certify` on the hard families
(10^5 nodes, and three of them at 10^6), every fast Laplacian solver and ``auto`` at three
accuracy tiers. :func:`write` renders their records: per family, size, solver and tier, the
core's verdict, the bound (``relest_opt.core.certify``), the true error in the same norm
(against a 1e-14 solve) and their ratio, the correction steps, and the check's seconds beside
the build's and the solve's. Figures: the bound over the true error (is it sharp?) and the
check's share of build + solve (is it cheap?), one point per run.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from relest_opt.core.record import Record
from relest_opt.reports.common import (
    describe_machines,
    provenance,
    pyplot,
    write_csv,
    write_readme,
)

SWEEP = "certify"
SHARP = 100.0  # the target: the bound within 100x of the true error
CHEAP = 0.2  # ... and the check at most 0.2 of the solve


def rows(records: Sequence[Record]) -> list[dict[str, Any]]:
    """One row per ``certificate`` run, in the sweep's order."""
    found = []
    for r in records:
        info = r.info or {}
        if info.get("measure") != "certificate":
            continue
        bound, error = info.get("bound"), info.get("true_error")
        check, build, solve = info.get("check_time"), r.build_time, r.solve_time
        ratio = bound / error if bound is not None and error and math.isfinite(bound) else None
        total = (build or 0.0) + (solve or 0.0)
        found.append(
            {
                "family": r.family,
                "size": r.size,
                "n": r.n,
                "solver": r.solver,
                "tier": _tier(r),
                "tol": r.residual_tol,
                "status": r.status,
                "iterations": r.iterations,
                "bound": bound,
                "true_error": error,
                "ratio": ratio,
                "steps": info.get("steps"),
                "source": info.get("source"),
                "tightened": info.get("tightened"),
                "build_s": build,
                "solve_s": solve,
                "check_s": check,
                "check_share_of_solve": check / solve if check is not None and solve else None,
                "check_share_of_total": check / total if check is not None and total else None,
            }
        )
    return found


def _tier(record: Record) -> str:
    label = record.label or record.solver
    return label.rsplit("@", 1)[1] if "@" in label else "default"


def _number(value: Any, form: str = ".2e") -> str:
    return "-" if value is None else format(value, form)


def _table(found: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| family | n | solver | tier | tol | status | bound | true error | bound / true | "
        "steps | check s | build + solve s | check share |",
        "| --- | ---: | --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in found:
        total = (row["build_s"] or 0.0) + (row["solve_s"] or 0.0)
        lines.append(
            f"| {row['family']} | {row['n']} | {row['solver']} | {row['tier']} | "
            f"{_number(row['tol'], '.0e')} | {row['status']} | {_number(row['bound'])} | "
            f"{_number(row['true_error'])} | {_number(row['ratio'], '.1f')} | "
            f"{row['steps'] if row['steps'] is not None else '-'} | "
            f"{_number(row['check_s'], '.3f')} | {total:.3f} | "
            f"{_number(row['check_share_of_total'], '.2f')} |"
        )
    return lines


def summary(found: Sequence[dict[str, Any]]) -> list[str]:
    """The counts the issue asks for: unsound bounds, converged runs beyond 100x, and the
    check's share at each size (over the runs that were bounded: a run whose residual misses
    its tolerance is not)."""
    converged = [r for r in found if r["status"] == "converged"]
    measured = [r for r in converged if r["ratio"] is not None]
    unsound = [r for r in measured if r["ratio"] < 1.0]
    loose = [r for r in measured if r["ratio"] > SHARP]
    lines = [
        f"- {len(found)} runs, {len(converged)} `converged`; of those with a true error above "
        f"0, {len(unsound)} have a bound below it (unsound) and {len(loose)} a bound more than "
        f"{SHARP:g}x above it.",
    ]
    if measured:
        ratios = sorted(r["ratio"] for r in measured)
        lines.append(
            f"- bound / true error over the converged runs: median {statistics.median(ratios):.1f}"
            f", range {ratios[0]:.2f}-{ratios[-1]:.1f}."
        )
    for size in sorted({r["size"] for r in found if r["size"]}):
        shares = [r["check_share_of_total"] for r in found if r["size"] == size and r["bound"]]
        shares = sorted(s for s in shares if s is not None)
        if shares:
            cheap = sum(s <= CHEAP for s in shares)
            lines.append(
                f"- {size:.0e} nodes: check / (build + solve) median "
                f"{statistics.median(shares):.2f}, "
                f"range {shares[0]:.2f}-{shares[-1]:.2f}; {cheap} of {len(shares)} runs within "
                f"{CHEAP:g}."
            )
    return lines


def _figure(
    found: Sequence[dict[str, Any]], key: str, label: str, line: float, title: str, path: Path
) -> Path:
    plt = pyplot()
    families = list(dict.fromkeys(r["family"] for r in found))
    solvers = list(dict.fromkeys(r["solver"] for r in found))
    markers = ["o", "s", "^", "D", "v", "P", "X"]
    fig, ax = plt.subplots(figsize=(9, 4.8))
    for k, solver in enumerate(solvers):
        xs, ys = [], []
        for r in found:
            if r["solver"] == solver and r[key] is not None and r["status"] == "converged":
                xs.append(families.index(r["family"]) + 0.08 * (k - len(solvers) / 2))
                ys.append(r[key])
        ax.scatter(xs, ys, marker=markers[k % len(markers)], label=solver, alpha=0.8)
    ax.axhline(line, color="black", linestyle="--", linewidth=1)
    ax.set_yscale("log")
    ax.set_xticks(range(len(families)), families, rotation=30, ha="right")
    ax.set_ylabel(label)
    ax.set_title(title)
    ax.legend(fontsize=8, ncol=3)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(out: Path, records: Sequence[Record], command: str) -> list[Path]:
    """Write ``README.md``, the figures and ``certify.csv`` under ``out`` from the records
    of the sweep ``certify``; return the paths written."""
    pyplot()
    out.mkdir(parents=True, exist_ok=True)
    found = rows(records)
    if not found:
        raise ValueError(
            f"no certificate runs: the report needs the runs of the sweep {SWEEP!r} "
            "(relest-opt certify)"
        )
    write_csv(out / "certify.csv", found)
    figures = [
        _figure(
            found,
            "ratio",
            "bound / true error",
            SHARP,
            f"Is the bound sharp? Each converged run (dashed: {SHARP:g}x)",
            out / "sharpness.png",
        ),
        _figure(
            found,
            "check_share_of_total",
            "check / (build + solve)",
            CHEAP,
            f"Is the check cheap? Each converged run (dashed: {CHEAP:g})",
            out / "cost.png",
        ),
    ]
    lines = [
        "# Certified at every size: the error bound against the true error",
        "",
        f"Generated by `{command}`; do not edit by hand. {len(records)} runs of the sweep "
        f"`{SWEEP}`, each its own process; `certify.csv` holds the rows of the table.",
        "",
        f"- machines: {describe_machines(records)}",
        *provenance(records),
        "",
        "Each run solves a fresh problem (the check's spanning tree is built in it) and keeps "
        "the core's certificate: the bound on the largest node error in the common gauge over "
        'the spread of x* (the norm of `ro.agreement`; `docs/design.md`, "Error bound"), '
        "beside the true error in that norm against x* from approx-chol-cg at residual 1e-14 "
        "(itself certified). `steps`: the correction steps the bound took; `check s`: the "
        "core's check (residual, bound and any continuation's verdict), timed apart from the "
        "build and the solve.",
        "",
        "## Summary",
        "",
        *summary(found),
        "",
        "## Every run",
        "",
        *_table(found),
        "",
    ]
    return [*write_readme(out, lines, figures), out / "certify.csv"]
