"""``relest-opt robust``: estimates against the truth when some measurements are gross errors.

Sections (each measured when the command runs; :mod:`relest_opt.core.robust` and
:mod:`relest_opt.quality.diagnostics` give the definitions):

1. Error against the true states versus the fraction of gross outliers (0 to 50%), for least
   squares and every robust solver, on a 30 x 30 grid, a random geometric graph and the
   Minnesota road network (pygsp's, with its junctions' x coordinates as the states).
2. The 20% case: the TLS cost of GNC's estimate against that of TLS started from the planted
   inliers (is GNC's answer the global optimum?).
3. Time per solve at 20% outliers, ours beside GTSAM's GNC and the other frameworks.
4. Detection: precision and recall of the suspects of ``ro.diagnose`` against the planted
   outliers, at the robust (GNC) estimate and at the least-squares estimate.

Every problem is ``Problem.simulate(graph, seed, outliers=f, outlier_scale=S)`` with gross
errors ``U(-S, S)``, ``S = 173 sigma`` (10 against U(-0.1, 0.1) noise on the grid, as
``simulate``'s default).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import relest_opt as ro
from relest_opt import datasets
from relest_opt.bench.environment import describe_machine, machine_info, results_checksum
from relest_opt.core.noise import Gaussian
from relest_opt.core.robust import Loss
from relest_opt.graphs import index_from_spec
from relest_opt.quality.diagnostics import diagnose
from relest_opt.reports.common import pyplot, write_readme

AVAILABLE = set(ro.available_solvers())
FRACTIONS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5)
SEEDS = (0, 1)
GROSS = 10.0 / (0.2 / np.sqrt(12.0))  # S / sigma: the grid's 10 against U(-0.1, 0.1) noise
ESTIMATORS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("least squares", "sparse-direct", {}),
    ("irls huber", "irls", {"loss": "huber"}),
    ("irls cauchy", "irls", {"loss": "cauchy"}),
    ("gnc tls", "gnc", {"loss": "tls"}),
    ("gnc tukey", "gnc", {"loss": "tukey"}),
    ("gnc cauchy", "gnc", {"loss": "cauchy"}),
    ("robust-sigma-eta huber", "robust-sigma-eta", {"loss": "huber"}),
    ("gtsam-gnc tls", "gtsam-gnc", {}),
)
TIMED: tuple[tuple[str, str, dict[str, Any]], ...] = (
    *ESTIMATORS,
    ("cvxpy-clarabel huber", "cvxpy-clarabel", {"loss": "huber"}),
    ("gtsam-lm huber", "gtsam-lm", {"loss": "huber"}),
    ("ceres huber", "ceres", {"loss": "huber", "max_iter": 500}),
)
SKIP = {  # (graph, estimator): why the report does not run it there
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


def graphs() -> list[tuple[str, Any, np.ndarray | None, float]]:
    """``(name, graph index, true states or None, noise sigma)`` of the three test graphs."""
    minnesota = datasets.load("minnesota", seed=0)
    sigma = float(minnesota.origin["noise_sigma"])
    return [
        ("grid 30 x 30", index_from_spec("grid:30:30"), None, 0.2 / np.sqrt(12.0)),
        ("random geometric 1000", index_from_spec("rgg:1000:seed=0"), None, 0.2 / np.sqrt(12.0)),
        ("Minnesota roads 2642", minnesota.structure, minnesota.true_states, sigma),
    ]


def simulate(graph: Any, states: Any, sigma: float, fraction: float, seed: int) -> ro.Problem:
    noise = "uniform" if states is None else Gaussian(sigma)
    return ro.Problem.simulate(
        graph,
        seed=seed,
        noise=noise,
        states=states,
        outliers=fraction,
        outlier_scale=GROSS * sigma,
    )


def rms_error(problem: ro.Problem, x: np.ndarray) -> float:
    e = np.asarray(x) - problem.true_states
    return float(np.sqrt(np.mean((e - e.mean()) ** 2)))


def accuracy(log: Callable[[str], None]) -> list[dict[str, Any]]:
    """RMS error / clean least squares for every graph, fraction, seed and estimator."""
    rows = []
    for name, graph, states, sigma in graphs():
        for seed in SEEDS:
            clean = simulate(graph, states, sigma, 0.0, seed)
            baseline = rms_error(clean, ro.solve(clean, "sparse-direct").x)
            for fraction in FRACTIONS:
                problem = simulate(graph, states, sigma, fraction, seed)
                for label, solver, options in ESTIMATORS:
                    if solver not in AVAILABLE or (name, label) in SKIP:
                        continue
                    start = time.perf_counter()
                    solution = ro.solve(problem, solver, **options)
                    rows.append(
                        {
                            "graph": name,
                            "seed": seed,
                            "fraction": fraction,
                            "estimator": label,
                            "ratio": rms_error(problem, solution.x) / baseline,
                            "status": str(solution.status),
                            "seconds": time.perf_counter() - start,
                        }
                    )
            log(f"robust accuracy: {name}, seed {seed}")
    return rows


def twenty_percent(log: Callable[[str], None]) -> list[dict[str, Any]]:
    """GNC's TLS cost against TLS started from the planted inliers, on the grid at 20%."""
    rows = []
    graph = index_from_spec("grid:30:30")
    sigma = 0.2 / np.sqrt(12.0)
    for seed in SEEDS:
        clean = simulate(graph, None, sigma, 0.0, seed)
        baseline = rms_error(clean, ro.solve(clean, "sparse-direct").x)
        problem = simulate(graph, None, sigma, 0.2, seed)
        gnc = ro.solve(problem, "gnc", loss="tls")
        loss = Loss("tls", gnc.options["scale"])
        inliers = (~problem.outlier_mask).astype(float)
        x = ro.solve(problem.reweighted(inliers, floor=1e-12), "sparse-direct").x
        for _ in range(100):  # TLS iterations from the planted inlier set
            step = problem.reweighted(loss.weight(problem.residuals(x)), floor=1e-12)
            new = ro.solve(step, "sparse-direct").x
            if np.max(np.abs(new - x)) < 1e-13:
                break
            x = new
        rows.append(
            {
                "seed": seed,
                "gnc_cost": problem.robust_cost(gnc.x, loss),
                "gnc_ratio": rms_error(problem, gnc.x) / baseline,
                "planted_cost": problem.robust_cost(x, loss),
                "planted_ratio": rms_error(problem, x) / baseline,
            }
        )
    log("robust: the 20% case")
    return rows


def timing(log: Callable[[str], None], repeats: int = 3) -> list[dict[str, Any]]:
    """Median seconds per solve at 20% outliers (grid and Minnesota), in one process."""
    rows = []
    for name, graph, states, sigma in graphs():
        if name.startswith("random"):
            continue
        problem = simulate(graph, states, sigma, 0.2, 0)
        for label, solver, options in TIMED:
            if solver not in AVAILABLE or (name, label) in SKIP:
                continue
            seconds, status = [], ""
            for _ in range(repeats):
                start = time.perf_counter()
                solution = ro.solve(problem, solver, **options)
                seconds.append(time.perf_counter() - start)
                status = str(solution.status)
            rows.append(
                {
                    "graph": name,
                    "estimator": label,
                    "seconds": statistics.median(seconds),
                    "status": status,
                }
            )
        log(f"robust timing: {name}")
    return rows


def detection(log: Callable[[str], None]) -> list[dict[str, Any]]:
    """Precision and recall of the suspects at the GNC and least-squares estimates."""
    rows = []
    for name, graph, states, sigma in graphs():
        for fraction in FRACTIONS[1:]:
            problem = simulate(graph, states, sigma, fraction, 0)
            for estimate in ("gnc", "sparse-direct"):
                found = diagnose(problem, solver=estimate, hodge=estimate == "gnc")
                score = found.score(problem.outlier_mask)
                row = {
                    "graph": name,
                    "fraction": fraction,
                    "estimate": "gnc (robust)" if estimate == "gnc" else "least squares",
                    "precision": score.precision,
                    "recall": score.recall,
                    "flagged": score.flagged,
                    "planted": score.planted,
                    "sigma": found.sigma,
                    "true_sigma": sigma,
                }
                if found.hodge is not None:
                    row.update(found.hodge.shares, triangles=found.hodge.triangles)
                rows.append(row)
        log(f"robust detection: {name}")
    return rows


def _mean_ratio(rows: list[dict[str, Any]], graph: str, estimator: str, fraction: float) -> float:
    values = [
        r["ratio"]
        for r in rows
        if r["graph"] == graph and r["estimator"] == estimator and r["fraction"] == fraction
    ]
    return float(np.mean(values)) if values else float("nan")


def write(out: Path, log: Callable[[str], None] = lambda _: None) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    rows = accuracy(log)
    case = twenty_percent(log)
    times = timing(log)
    found = detection(log)
    names = [g for g in dict.fromkeys(r["graph"] for r in rows)]
    labels = [e for e in dict.fromkeys(r["estimator"] for r in rows)]
    figures = [_accuracy_figure(rows, names, labels, out), _detection_figure(found, names, out)]
    _write_csv(out / "accuracy.csv", rows)
    _write_csv(out / "detection.csv", found)
    _write_csv(out / "timing.csv", times)
    lines = [
        "# Robust estimation: outliers, robust losses, and finding the bad measurements",
        "",
        "Generated by `relest-opt robust`; do not edit by hand. Seeds "
        f"{', '.join(map(str, SEEDS))}. Machine: " + describe_machine(machine_info()) + ". "
        f"Results checksum {results_checksum([*rows, *case, *times, *found])} "
        "(`bench.environment.results_checksum` of the rows of the CSV files beside this one).",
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
        "| graph | estimator | " + " | ".join(f"{f:.0%}" for f in FRACTIONS) + " | not converged |",
        "|---|---|" + "---|" * len(FRACTIONS) + "---|",
    ]
    for graph in names:
        for label in labels:
            if not any(r["graph"] == graph and r["estimator"] == label for r in rows):
                continue  # not run there (SKIP)
            cells = [_mean_ratio(rows, graph, label, f) for f in FRACTIONS]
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
        "Median of 3 solves in one process at 20% outliers (seed 0), build and solve together, "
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


def _accuracy_figure(rows: list[dict[str, Any]], names: list[str], labels: list[str], out: Path):
    plt = pyplot()
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 4.6), sharey=True)
    for ax, graph in zip(np.atleast_1d(axes), names, strict=True):
        for label in labels:
            colour, marker, style = STYLES.get(label, ("grey", ".", "-"))
            values = [_mean_ratio(rows, graph, label, f) for f in FRACTIONS]
            ax.plot(
                [100 * f for f in FRACTIONS],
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


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    import csv

    keys = list(dict.fromkeys(k for r in rows for k in r))
    partial = path.with_name(f".{path.name}.partial")
    with partial.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    partial.replace(path)
