"""Performance profiles (Dolan and Moré 2002) and data profiles (Moré and Wild 2009) of the
records of a sweep: the standard way to compare solvers over a test set.

A *problem* is one (graph, seed) instance; a solver's time on it is build + solve (the
median of its repetitions) when the run succeeded (the core said ``converged`` and the
estimate agrees with the reference), infinite otherwise.

- Performance profile: ``rho_s(tau)`` = the share of the problems on which solver ``s`` is
  within a factor ``tau`` of the fastest solver on that problem (``rho_s(1)``: how often it
  is the fastest; ``rho_s(inf)``: how often it succeeds). Only the problems every profiled
  solver was given are counted, so the ratios compare like with like.
- Data profile: ``d_s(kappa)`` = the share of the problems solver ``s`` solves within
  ``kappa`` microseconds per nonzero of ``L`` (``nnz = n + 2 edges``), the cost measure of
  the Laplacian-solver literature (Gao, Kyng and Spielman 2023), over every problem it was
  given: a budget per unit of problem size, as Moré and Wild's budget per ``n + 1``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from relest_opt.core.record import Record

TAUS = (1.0, 2.0, 4.0, 10.0, 100.0)  # the performance-profile points tabulated
KAPPAS = (1.0, 10.0, 100.0, 1000.0)  # microseconds per nonzero, tabulated
PANEL = 8  # series per panel at most


@dataclass(frozen=True)
class Profiles:
    labels: tuple[str, ...]
    problems: int  # problems of the performance profile: every (graph, seed) of the records
    ratios: dict[str, np.ndarray]  # per label: time / best time on each problem
    cost: dict[str, np.ndarray]  # per label: microseconds per nonzero, inf where it failed

    def performance(self, label: str, tau: float) -> float:
        return float(np.mean(self.ratios[label] <= tau)) if self.problems else math.nan

    def data(self, label: str, kappa: float) -> float:
        values = self.cost[label]
        return float(np.mean(values <= kappa)) if values.size else math.nan


def profiles(records: Sequence[Record]) -> Profiles:
    """The performance and data profiles of ``records`` (module text)."""
    labels = tuple(dict.fromkeys(r.label for r in records))
    by_label: dict[str, dict[tuple[str, int | None], Record]] = {label: {} for label in labels}
    for record in records:
        by_label[record.label][(record.graph, record.seed)] = record
    order = sorted({p for runs in by_label.values() for p in runs}, key=str)
    times = {
        label: np.array(
            [_time(by_label[label][p]) if p in by_label[label] else math.inf for p in order],
            dtype=float,
        )
        for label in labels
    }
    best = np.min(np.vstack(list(times.values())), axis=0) if order else np.zeros(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = {
            label: np.where(np.isfinite(best), times[label] / best, np.inf) for label in labels
        }
    cost = {
        label: np.array([_per_nonzero(r) for r in by_label[label].values()], dtype=float)
        for label in labels
    }
    return Profiles(labels=labels, problems=len(order), ratios=ratios, cost=cost)


def _time(record: Record) -> float:
    if not record.success or record.build_time is None or record.solve_time is None:
        return math.inf
    return max(float(record.build_time + record.solve_time), 1e-9)


def _per_nonzero(record: Record) -> float:
    time = _time(record)
    nonzeros = (record.n or 0) + 2 * (record.edges or 0)
    return 1e6 * time / nonzeros if nonzeros and math.isfinite(time) else math.inf


def ranked(result: Profiles) -> list[str]:
    """Labels, best first: by the area under the performance profile on a log axis up to
    ``tau = 100`` (then by the data profile at 100 us per nonzero)."""
    grid = np.logspace(0, 2, 41)

    def area(label: str) -> tuple[float, float]:
        shares = [result.performance(label, t) for t in grid]
        return (-float(np.nansum(shares)), -result.data(label, 100.0))

    return sorted(result.labels, key=area)


def table(result: Profiles) -> list[str]:
    """The numbers behind the figures, as Markdown."""
    head = " | ".join(f"rho({t:g})" for t in TAUS)
    data = " | ".join(f"d({k:g} us/nnz)" for k in KAPPAS)
    lines = [
        "## Performance and data profiles",
        "",
        f"Performance profile `rho(tau)`: share of the {result.problems} problems (graph, "
        "seed) on which the solver succeeded within `tau` times the fastest one's time "
        "(build + solve); a problem it was not given counts as unsolved. Data profile "
        "`d(kappa)`: share of the solver's own problems solved "
        "within `kappa` microseconds per nonzero of L (`n + 2 edges`), over all its runs. "
        "Dolan and Moré (2002), Moré and Wild (2009); `relest_opt/reports/profiles.py`.",
        "",
        f"| solver | {head} | {data} |",
        "|---|" + "---|" * (len(TAUS) + len(KAPPAS)),
    ]
    for label in ranked(result):
        perf = " | ".join(f"{result.performance(label, t):.2f}" for t in TAUS)
        cost = " | ".join(f"{result.data(label, k):.2f}" for k in KAPPAS)
        lines.append(f"| `{label}` | {perf} | {cost} |")
    return [*lines, ""]


def write_csv(result: Profiles, path: Path) -> Path:
    """``profiles.csv``: every label's profile values on the tabulated points."""
    import csv

    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["solver", *(f"rho_{t:g}" for t in TAUS), *(f"d_{k:g}" for k in KAPPAS)])
        for label in ranked(result):
            writer.writerow(
                [
                    label,
                    *(f"{result.performance(label, t):.4f}" for t in TAUS),
                    *(f"{result.data(label, k):.4f}" for k in KAPPAS),
                ]
            )
    return path


MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*")
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
           "tab:pink", "black")  # fmt: skip


def figures(result: Profiles, out: Path, plt: Any) -> list[Path]:
    """``performance_profile.png`` and ``data_profile.png``: one question each, the solvers in
    panels of at most ``PANEL`` series, best first, each series its own colour and marker."""
    order = ranked(result)
    panels = [order[i : i + PANEL] for i in range(0, len(order), PANEL)] or [[]]
    paths = []
    for name, question, xlabel, grid, value in (
        (
            "performance_profile",
            f"Within what factor of the fastest? ({result.problems} problems)",
            "tau: time / fastest time on the problem (log)",
            np.logspace(0, 3, 121),
            result.performance,
        ),
        (
            "data_profile",
            "Solved within what budget per nonzero of L?",
            "kappa: microseconds per nonzero of L (log)",
            np.logspace(-1, 4, 121),
            result.data,
        ),
    ):
        columns = min(2, len(panels))
        rows = math.ceil(len(panels) / columns)
        fig, axes = plt.subplots(
            rows, columns, figsize=(6.0 * columns, 4.2 * rows), sharey=True, squeeze=False
        )
        for ax in axes.ravel()[len(panels) :]:
            ax.set_visible(False)
        for k, (ax, labels) in enumerate(zip(axes.ravel(), panels, strict=False)):
            for j, label in enumerate(labels):
                ax.step(
                    grid,
                    [value(label, x) for x in grid],
                    where="post",
                    color=COLOURS[j % len(COLOURS)],
                    marker=MARKERS[j % len(MARKERS)],
                    markevery=20,
                    label=label,
                )
            ax.set_xscale("log")
            ax.set_ylim(0, 1.02)
            ax.set_xlabel(xlabel)
            ax.set_title(f"solvers ranked {k * PANEL + 1}-{k * PANEL + len(labels)}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(loc="lower right", fontsize=8)
        for row in axes:
            row[0].set_ylabel("share of problems")
        fig.suptitle(question)
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
