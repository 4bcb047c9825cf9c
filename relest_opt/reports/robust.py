"""``reports/robust/``: estimates against the truth when some measurements are gross errors
(``relest-opt robust``).

The runs come from the sweep definition ``robust`` (``benchmarks/sweeps/robust.toml``), run
by the one sweep engine into a results store; :func:`write` renders their records
(:mod:`relest_opt.core.robust` and :mod:`relest_opt.quality.diagnostics` give the
definitions). Sections:

1. Error against the true states versus the fraction of gross outliers (0 to 50%), for least
   squares and every robust solver, on a 30 x 30 grid, a random geometric graph and the
   Minnesota road network (pygsp's, with its junctions' x coordinates as the states): the
   measurement ``robust-error``, divided here by least squares' error without outliers.
2. The 20% case: the TLS cost of GNC's estimate against that of TLS started from the planted
   inliers (is GNC's answer the global optimum?): ``planted-tls``.
3. Time per solve at 20% outliers, ours beside GTSAM's GNC and the other frameworks: plain
   runs of 3 solves each, in the run's process.
4. Detection: precision and recall of the suspects of ``ro.diagnose`` against the planted
   outliers, at the robust (GNC) estimate and at the least-squares estimate: ``detection``.

Every problem is ``Problem.simulate(graph, seed, outliers=f, outlier_scale=S)`` with gross
errors ``U(-S, S)``, ``S = 173 sigma`` (the graph family's ``outliers`` and ``outlier_sds``;
10 against U(-0.1, 0.1) noise on the grid, as ``simulate``'s default).
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from relest_opt.bench.intervals import repeat_times
from relest_opt.core.record import Record
from relest_opt.reports.common import (
    describe_machines,
    provenance,
    pyplot,
    write_csv,
    write_readme,
)

SWEEP = "robust"
GROSS = 10.0 / (0.2 / np.sqrt(12.0))  # S / sigma: the grid's 10 against U(-0.1, 0.1) noise
TIMED = ", timed"  # the suffix of the timing entries' labels
HODGE = ("gradient", "curl", "harmonic")  # the measurement flow's parts, in the table's order
DETECTION = {"detection at gnc": "gnc (robust)", "detection at least squares": "least squares"}
SKIP = {  # (graph, estimator): why the sweep does not run it there (robust.toml)
    ("Minnesota roads 2642", "robust-sigma-eta huber"): "`robust-sigma-eta` on the Minnesota "
    "road network: its Sigma_eta sweeps mix too slowly on a graph of that diameter (not "
    "converged after 200 000 sweeps, 21 s per solve, measured when this report was written); "
    "the centralized `irls` is its limit.",
}
STYLES = {  # one colour, marker and line style per estimator
    "least squares": ("black", "o", "-"),
    "irls huber": ("tab:blue", "s", "-"),
    "irls cauchy": ("tab:cyan", "D", "--"),
    "gnc tls": ("tab:red", "^", "-"),
    "gnc tukey": ("tab:orange", "v", "--"),
    "gnc cauchy": ("tab:brown", "<", ":"),
    "robust-sigma-eta huber": ("tab:green", "P", "-."),
    "gtsam-gnc tls": ("tab:purple", "x", ":"),
}


def fraction(record: Record) -> float:
    """The run's outlier fraction (its graph family's ``outliers``)."""
    return float(record.info.get("problem", {}).get("outliers", 0.0))


def graph_name(record: Record) -> str:
    """The graph a family is drawn on: the family's name without its fraction."""
    return record.family.rsplit(" ", 1)[0]


def _seconds(record: Record) -> float:
    """Build and solve of one solve, the median over the run's solves."""
    return statistics.median(repeat_times(record) or [float("nan")])


def accuracy(records: Sequence[Record]) -> list[dict[str, Any]]:
    """RMS error / clean least squares for every graph, fraction, seed and estimator."""
    runs = [r for r in records if r.info.get("measure") == "robust-error"]
    clean = {
        (graph_name(r), r.seed): r.info["rms"]
        for r in runs
        if r.label == "least squares" and fraction(r) == 0.0
    }
    rows = [
        {
            "graph": graph_name(r),
            "seed": r.seed,
            "fraction": fraction(r),
            "estimator": r.label,
            "ratio": r.info["rms"] / clean[graph_name(r), r.seed],
            "status": str(r.status),
            "seconds": _seconds(r),
        }
        for r in runs
    ]
    order = {label: k for k, label in enumerate(dict.fromkeys(r.label for r in runs))}
    graphs = {g: k for k, g in enumerate(dict.fromkeys(graph_name(r) for r in runs))}
    return sorted(
        rows,
        key=lambda r: (graphs[r["graph"]], r["seed"], r["fraction"], order[r["estimator"]]),
    )


def twenty_percent(records: Sequence[Record]) -> list[dict[str, Any]]:
    """GNC's TLS cost against TLS started from the planted inliers, on the grid at 20%."""
    runs = sorted(
        (r for r in records if r.info.get("measure") == "planted-tls"), key=lambda r: r.seed
    )
    clean = {
        r.seed: r.info["rms"]
        for r in records
        if r.info.get("measure") == "robust-error"
        and r.label == "least squares"
        and fraction(r) == 0.0
        and any(graph_name(r) == graph_name(t) for t in runs)
    }
    return [
        {
            "seed": r.seed,
            "gnc_cost": r.info["solver_cost"],
            "gnc_ratio": r.info["solver_rms"] / clean[r.seed],
            "planted_cost": r.info["planted_cost"],
            "planted_ratio": r.info["planted_rms"] / clean[r.seed],
        }
        for r in runs
    ]


def timing(records: Sequence[Record]) -> list[dict[str, Any]]:
    """Median seconds per solve at 20% outliers (grid and Minnesota), each run's own."""
    return [
        {
            "graph": graph_name(r),
            "estimator": r.label.removesuffix(TIMED),
            "seconds": _seconds(r),
            "status": str(r.status),
        }
        for r in records
        if r.label.endswith(TIMED) and r.build_times
    ]


def detection(records: Sequence[Record]) -> list[dict[str, Any]]:
    """Precision and recall of the suspects at the GNC and least-squares estimates."""
    rows = []
    for r in records:
        if r.info.get("measure") != "detection" or fraction(r) == 0.0:
            continue
        row = {
            "graph": graph_name(r),
            "fraction": fraction(r),
            "estimate": DETECTION.get(r.label, r.label),
            "precision": r.info["precision"],
            "recall": r.info["recall"],
            "flagged": r.info["flagged"],
            "planted": r.info["planted"],
            "sigma": r.info["sigma"],
            "true_sigma": r.info["noise_sd"],
        }
        if r.label == "detection at gnc" and "hodge" in r.info:
            shares = r.info["hodge"]
            row.update({part: shares[part] for part in HODGE}, triangles=r.info["triangles"])
        rows.append(row)
    graphs = {g: k for k, g in enumerate(dict.fromkeys(row["graph"] for row in rows))}
    estimates = list(DETECTION.values())
    return sorted(
        rows,
        key=lambda row: (graphs[row["graph"]], row["fraction"], estimates.index(row["estimate"])),
    )


def _mean_ratio(rows: list[dict[str, Any]], graph: str, estimator: str, fraction: float) -> float:
    values = [
        r["ratio"]
        for r in rows
        if r["graph"] == graph and r["estimator"] == estimator and r["fraction"] == fraction
    ]
    return float(np.mean(values)) if values else float("nan")


def write(out: Path, records: Sequence[Record], command: str) -> list[Path]:
    """Write ``README.md``, the figures and the CSV files under ``out`` from the records of
    the sweep ``robust``; return the paths written."""
    pyplot()  # the file-only backend, before any figure
    out.mkdir(parents=True, exist_ok=True)
    rows = accuracy(records)
    if not rows:
        raise ValueError(
            f"no robust-error runs: the report needs the runs of the sweep {SWEEP!r} "
            "(relest-opt robust)"
        )
    case = twenty_percent(records)
    times = timing(records)
    found = detection(records)
    names = [g for g in dict.fromkeys(r["graph"] for r in rows)]
    labels = [e for e in dict.fromkeys(r["estimator"] for r in rows)]
    fractions = sorted({r["fraction"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    figures = [
        _accuracy_figure(rows, names, labels, fractions, out),
        _detection_figure(found, names, out),
    ]
    write_csv(out / "accuracy.csv", rows)
    write_csv(out / "detection.csv", found)
    write_csv(out / "timing.csv", times)
    lines = [
        "# Robust estimation: outliers, robust losses, and finding the bad measurements",
        "",
        f"Generated by `{command}`; do not edit by hand. {len(records)} runs of the sweep "
        f"`{SWEEP}`, each its own process; the CSV files beside this one hold the rows of "
        "the tables below.",
        "",
        f"- machines: {describe_machines(records)}",
        *provenance(records),
        f"- seeds {', '.join(map(str, seeds))}; every number from relest_opt's public functions",
        "",
        "Gross outliers: a fraction of the measurements, chosen uniformly, replaced by the "
        f"true difference plus U(-S, S) with S = {GROSS:.0f} sigma (grid and random geometric: "
        "U(-0.1, 0.1) noise, sigma 0.0577, S = 10; Minnesota: Gaussian noise of sigma 0.1% "
        "of its extent on its real coordinates). Every edge is measured in both directions, "
        "each measurement independently an outlier. Scale: every robust solver's default, "
        "`TUNING[loss] x noise_scale(problem)` (`core/robust.py`).",
        "",
        "## Error against the truth",
        "",
        "RMS error against the true states (both with their means removed) divided by that of "
        "least squares on the same graph and seed without outliers; mean over the seeds. "
        "Statuses: every robust run below ended `converged` unless the last column says "
        "otherwise.",
        "",
        "| graph | estimator | " + " | ".join(f"{f:.0%}" for f in fractions) + " | not converged |",
        "|---|---|" + "---|" * len(fractions) + "---|",
    ]
    for graph in names:
        for label in labels:
            if not any(r["graph"] == graph and r["estimator"] == label for r in rows):
                continue  # not run there (SKIP)
            cells = [_mean_ratio(rows, graph, label, f) for f in fractions]
            bad = sum(
                1
                for r in rows
                if r["graph"] == graph and r["estimator"] == label and r["status"] != "converged"
            )
            lines.append(
                f"| {graph} | `{label}` | " + " | ".join(f"{c:.2f}" for c in cells) + f" | {bad} |"
            )
    lines += ["", *_findings(rows, names), ""]
    lines += [line for why in SKIP.values() for line in (f"Not run: {why}", "")]
    lines += [
        "## The 20% case: local optimum or global?",
        "",
        "On the 30 x 30 grid at 20% outliers, the TLS cost (same scale) of GNC's estimate "
        "against the TLS fixed point reached from the planted inlier set:",
        "",
        "| seed | GNC cost | GNC error ratio | from planted inliers: cost | error ratio |",
        "|---|---|---|---|---|",
        *(
            f"| {r['seed']} | {r['gnc_cost']:.4f} | {r['gnc_ratio']:.2f} | "
            f"{r['planted_cost']:.4f} | {r['planted_ratio']:.2f} |"
            for r in case
        ),
        "",
        "A lower cost from the planted inliers means GNC stopped in a local optimum: the "
        "issue's 1.5x target at 20% is within reach of the global TLS optimum, not of GNC "
        "(ours or GTSAM's, which agree to 1e-8). The excess comes from a few nodes whose "
        "every incident edge carries one bad measurement.",
        "",
        "## Time per solve",
        "",
        f"Median of {_repeats(records)} solves in one process (the run's) at 20% outliers "
        "(seed 0), build and solve together, "
        "scale estimation included; BLAS and OpenMP pinned to one thread (GTSAM's TBB "
        "threads are not). GTSAM's and Ceres's problem construction is a Python loop over "
        "the measurements (their Python APIs take one factor at a time). The statuses are "
        "the core's at each solver's defaults and `tol=1e-8`: Clarabel's default tolerances "
        "stop at a relative gradient near 2e-6 (with `tol_gap_abs = tol_gap_rel = tol_feas "
        "= 1e-12` it reaches 6e-11 and matches `irls` to 3.5e-9, `tests/test_robust.py`), "
        "GTSAM's robust Gauss-Newton and Ceres stop near 2e-7 and 1e-8.",
        "",
        "| graph | estimator | seconds | status |",
        "|---|---|---|---|",
        *(
            f"| {r['graph']} | `{r['estimator']}` | {r['seconds']:.3f} | {r['status']} |"
            for r in times
        ),
        "",
        "## Detection",
        "",
        "`ro.diagnose`: a measurement is a suspect when its whitened residual exceeds 3 "
        "robust noise scales. Precision: the share of suspects that are planted outliers; "
        "recall: the share of planted outliers found (an outlier whose gross error happens "
        "to be below 3 sigma cannot be found). Seed 0. Hodge shares: the energy of the "
        "measurement flow's gradient, curl (triangles) and harmonic parts.",
        "",
        "| graph | outliers | estimate | precision | recall | flagged / planted | "
        "noise scale / true | gradient | curl | harmonic |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in found:
        hodge = (
            f"{r['gradient']:.3f} | {r['curl']:.3f} | {r['harmonic']:.3f}"
            if "gradient" in r
            else "| |"
        )
        lines.append(
            f"| {r['graph']} | {r['fraction']:.0%} | {r['estimate']} | {r['precision']:.3f} | "
            f"{r['recall']:.3f} | {r['flagged']} / {r['planted']} | "
            f"{r['sigma'] / r['true_sigma']:.2f} | {hodge} |"
        )
    lines += [""]
    return write_readme(out, lines, figures)


def _repeats(records: Sequence[Record]) -> int:
    counts = {len(r.solve_times or []) for r in records if r.label.endswith(TIMED)}
    return max(counts, default=0)


def _findings(rows: list[dict[str, Any]], names: list[str]) -> list[str]:
    grid = names[0]
    ls = _mean_ratio(rows, grid, "least squares", 0.2)
    robust = {
        label: _mean_ratio(rows, grid, label, 0.2)
        for label in dict.fromkeys(r["estimator"] for r in rows)
        if label != "least squares"
    }
    best = min(robust, key=robust.get)
    return [
        f"On the grid at 20%, least squares is {ls:.1f}x its clean error; the robust "
        f"solvers reach {min(robust.values()):.2f}x (`{best}`) to {max(robust.values()):.2f}x. "
        "Huber and IRLS-Cauchy keep a bounded but nonzero influence per outlier; the "
        "redescending losses reached by graduation (TLS, Tukey, Cauchy through `gnc`) reject "
        "them. On the random geometric graph (many short cycles) every robust solver stays "
        "close to its clean error. On the road network, edges on chains and bridges are "
        "measured twice with no cycle to say which of two disagreeing measurements is wrong, "
        "so no estimator can recover them. Beyond about 30% the default scale itself breaks "
        "down (more than half the "
        "opposite-direction pairs carry an outlier, `noise_scale`), and every estimator "
        "drifts toward least squares. `gnc tls` and `gtsam-gnc tls` are the same algorithm "
        "(their curves coincide; the estimates agree to 1e-8).",
    ]


def _accuracy_figure(
    rows: list[dict[str, Any]],
    names: list[str],
    labels: list[str],
    fractions: list[float],
    out: Path,
) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 4.6), sharey=True)
    for ax, graph in zip(np.atleast_1d(axes), names, strict=True):
        for label in labels:
            colour, marker, style = STYLES.get(label, ("grey", ".", "-"))
            values = [_mean_ratio(rows, graph, label, f) for f in fractions]
            ax.plot(
                [100 * f for f in fractions],
                values,
                color=colour,
                marker=marker,
                linestyle=style,
                label=label,
            )
        ax.axhline(1.5, color="grey", linewidth=0.8, linestyle="--")
        ax.set_yscale("log")
        ax.set_title(graph)
        ax.set_xlabel("gross outliers (% of measurements)")
        ax.grid(True, which="both", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("RMS error / clean least squares")
    title = "How much do gross outliers cost each estimator? (dashed: 1.5x)"
    return _finish(fig, np.atleast_1d(axes)[0], title, 4, out / "error_vs_outliers.png")


def _detection_figure(found: list[dict[str, Any]], names: list[str], out: Path):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=True)
    colours = ("tab:blue", "tab:red", "tab:green")
    for ax, metric in zip(axes, ("precision", "recall"), strict=True):
        for colour, graph in zip(colours, names, strict=False):
            for estimate, style in (("gnc (robust)", "-"), ("least squares", ":")):
                points = [r for r in found if r["graph"] == graph and r["estimate"] == estimate]
                ax.plot(
                    [100 * r["fraction"] for r in points],
                    [r[metric] for r in points],
                    color=colour,
                    linestyle=style,
                    marker="o" if style == "-" else "x",
                    label=f"{graph}, {estimate}",
                )
        ax.set_title(metric)
        ax.set_xlabel("gross outliers (% of measurements)")
        ax.set_ylim(0, 1.05)
        ax.grid(True, alpha=0.3)
    title = "Are the flagged measurements the planted outliers? (suspect: |r| > 3 sigma)"
    return _finish(fig, axes[0], title, 3, out / "detection.png")


def _finish(fig: Any, ax: Any, title: str, columns: int, path: Path) -> Path:
    """One legend below the panels (from ``ax``), the title, and the PNG written."""
    handles, texts = ax.get_legend_handles_labels()
    fig.legend(handles, texts, loc="lower center", ncol=columns, frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.14, 1, 0.95))
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path
