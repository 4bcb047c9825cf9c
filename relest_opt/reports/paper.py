"""``reports/paper/``: the paper's Tables I-II and Figures 1-4 (``relest-opt reproduce``).

The runs come from the sweep definition ``paper`` (``benchmarks/sweeps/paper.toml``), run by
the one sweep engine into a results store; :func:`write` renders their records. Table I and
Figure 1 come from the measurement ``ring-closed-forms`` (the ring's closed forms against its
numerical spectrum, n = 3..200), Table II from ``spectra`` (the fixed constructions, and each
random family over its draws in one run), Figure 2 and Figures 3-4 from ``trace`` runs of
Sigma_0 and Sigma_eta* (the curves, and the states on the small graphs) and from plain runs of
Sigma_eta* to residual 1e-8 checked against ``pinv`` (:mod:`relest_opt.bench.measures`). The
paper's printed values are copied here only to be set beside ours. Seeded and deterministic:
two runs give identical tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from relest_opt.core.record import Record
from relest_opt.reports.common import describe_machines, provenance, pyplot

SWEEP = "paper"
SEED = 0
ITERATIONS_FIG2 = 20
ITERATIONS_FIG34 = 60
ROUNDOFF_FLOOR = 1e-16  # plots stop here: below it the gap is rounding error in x

# Table II as printed: diameter, eta*, r_0, r_eta* (None where the paper prints '-').
PAPER_TABLE_II: dict[str, tuple[int, float, float, float | None]] = {
    "K36": (1, 0.0278, 0.0286, 0.0),
    "C36(1,2)": (9, 0.0, 0.9623, None),
    "R36(3)": (7, 0.0, 0.9359, None),
    "Gamma36(3)": (6, 0.0557, 1.0, 0.8885),
    "G(36,0.1)": (6, 0.0, 0.9262, None),
    "G(36,0.2)": (6, 0.0, 0.8561, None),
    "G(36,0.4)": (6, 0.0111, 0.8317, 0.8114),
    "G(36,0.8)": (5, 0.0182, 0.8025, 0.7696),
}
# The graph families of the sweep (paper.toml), in the order the tables show them.
FIXED = ("K36", "C36(1,2)", "Gamma36(3)")
RANDOM = ("R36(3)", "G(36,0.1)", "G(36,0.2)", "G(36,0.4)", "G(36,0.8)")
SMALL = ("regular non-circulant, n=8", "non-regular bipartite, n=5", "non-regular small world, n=7")
PATH3 = "P3"
# The sweep's entries, by label.
RING = "ring closed forms"
SPECTRUM = "spectrum"
DRAWS = "spectra over draws"
SIGMA0_FIG2 = "sigma0 20 steps"
SIGMA_ETA_FIG2 = "sigma-eta* 20 steps"
SIGMA_ETA_FIG34 = "sigma-eta* 60 steps"
SIGMA_ETA_FULL = "sigma-eta* to 1e-8"
RING_KEYS = ("lambda_1", "lambda_max", "sigma", "eta_star", "rate_eta_star")


@dataclass
class Section:
    title: str
    lines: list[str]


FIGURES = ("fig1_ring_rate.png", "fig2_small_topologies.png", "fig34_cost_36_nodes.png")


class Runs:
    """The sweep's records by graph family and entry label."""

    def __init__(self, records: Sequence[Record]) -> None:
        self.by = {(r.family, r.label): r for r in records}

    def __call__(self, family: str, label: str) -> Record:
        record = self.by.get((family, label))
        if record is None:
            raise ValueError(
                f"no record of {label!r} on {family!r}: the report needs every run of the "
                f"sweep {SWEEP!r} (relest-opt reproduce)"
            )
        return record

    def info(self, family: str, label: str) -> dict[str, Any]:
        return self(family, label).info


def draws_of(records: Sequence[Record]) -> int:
    """How many draws per random family the records hold."""
    counts = {len(r.info["drawn"]["seeds"]) for r in records if r.label == DRAWS}
    return max(counts) if counts else 0


def write(out: Path, records: Sequence[Record], command: str) -> list[Path]:
    """Write ``README.md`` and the figures under ``out`` from the records of the sweep
    ``paper``; return the paths written."""
    pyplot()  # the file-only backend, before any figure
    out.mkdir(parents=True, exist_ok=True)
    runs = Runs(records)
    draws = draws_of(records)
    sections = [_table1_and_figure1(runs, out), _figure2(runs, out)]
    table2, findings, dense = _table2(runs, draws)
    sections += [table2, _figures34(runs, out), _findings(runs, findings, dense)]
    text = _document(sections, records, draws, command)
    path = out / "README.md"
    path.write_text(text)
    return [path, *(out / name for name in FIGURES)]


# ---------------------------------------------------------------------- Table I, Figure 1
def _table1_and_figure1(runs: Runs, out: Path) -> Section:
    plt = pyplot()

    ring = runs.info("ring", RING)
    worst, forms = ring["worst"], ring["forms"]
    ns = np.asarray(ring["sizes"])
    lines = [
        f"Closed forms of Table I against `spectral_summary` of the ring, n = {ns[0]}..{ns[-1]}.",
        "",
        f"| quantity | largest discrepancy, n = {ns[0]}..{ns[-1]} | n = 36: closed form | "
        "n = 36: n -> inf form | n = 37: closed form | n = 37: n -> inf form |",
        "|---|---|---|---|---|---|",
    ]
    for key in RING_KEYS:
        row = [f"`{key}`", f"{worst[key]:.1e}"]
        for n in ("36", "37"):
            row += [f"{forms[n]['closed'][key]:.6f}", f"{forms[n]['asymptotic'][key]:.6f}"]
        lines.append("| " + " | ".join(row) + " |")
    fig, ax = plt.subplots(figsize=(6, 3.6))
    closed = np.asarray(ring["rate_closed"])
    for parity, style in ((1, "-"), (0, "--")):
        subset = ns % 2 == parity
        ax.plot(
            ns[subset],
            closed[subset],
            style,
            label=f"closed form, n {'odd' if parity else 'even'}",
        )
    ax.plot(ns[::4], ring["rate_numeric"][::4], "k.", ms=4, label="numerical spectrum")
    ax.set(xlabel="n", ylabel="r_eta*", title="Fig. 1: optimal rate of Sigma_eta on the ring")
    ax.legend()
    fig.tight_layout()
    _save(fig, out / FIGURES[0])
    lines += ["", "![Figure 1](fig1_ring_rate.png)"]
    return Section("Table I and Figure 1: the ring", lines)


# ---------------------------------------------------------------------- Figure 2
def _figure2(runs: Runs, out: Path) -> Section:
    plt = pyplot()

    fig, axes = plt.subplots(4, 3, figsize=(12, 12))
    lines = [
        f"Uniform noise U(-0.1, 0.1), seed {SEED}, x(0) = 0, {ITERATIONS_FIG2} iterations; "
        "the cost is shown as the gap to the optimum cost (nonzero with noisy data). The "
        "MSE of eq. (20) compares x(t) with the minimum-norm x*; in a common gauge both are "
        "centred first. On a non-regular graph the distributed limit is "
        "x* - (d^T x*/1^T d) 1, so the paper's MSE plateaus at (d^T x*/1^T d)^2.",
        "",
        "| graph | eta* | Sigma_0 converges | MSE(20) as defined | MSE(20) common gauge "
        "| predicted plateau (d^T x*/1^T d)^2 |",
        "|---|---|---|---|---|---|",
    ]
    for column, label in enumerate(SMALL):
        summary = runs.info(label, SPECTRUM)
        traces = {
            "Sigma_0": runs.info(label, SIGMA0_FIG2),
            "Sigma_eta*": runs.info(label, SIGMA_ETA_FIG2),
        }
        graph = nx.Graph()
        graph.add_nodes_from(traces["Sigma_eta*"]["nodes"])
        graph.add_edges_from(tuple(edge) for edge in traces["Sigma_eta*"]["edges"])
        nx.draw(
            graph,
            pos=nx.spring_layout(graph, seed=1),
            ax=axes[0, column],
            with_labels=True,
            node_color="#9ecae1",
        )
        axes[0, column].set_title(label)
        for name, run in traces.items():
            t = run["steps"]
            mse, mse_gauge = np.asarray(run["mse"]), np.asarray(run["mse_gauge"])
            axes[1, column].semilogy(t, run["cost_gap"], label=name)
            axes[2, column].semilogy(t, np.maximum(mse, 1e-18), label=f"{name}, eq. (20)")
            axes[2, column].semilogy(
                t, np.maximum(mse_gauge, 1e-18), ":", label=f"{name}, common gauge"
            )
            if name == "Sigma_eta*":
                axes[3, column].plot(t, run["states"], "-")
                lines.append(
                    f"| {label} | {summary['eta_star']:.4f} | "
                    f"{'no (bipartite)' if summary['is_bipartite'] else 'yes'} | "
                    f"{mse[-1]:.3e} | {mse_gauge[-1]:.3e} | {run['plateau']:.3e} |"
                )
        axes[1, column].set(title="cost gap phi(x(t)) - phi(x*)", xlabel="t")
        axes[1, column].set_ylim(bottom=ROUNDOFF_FLOOR)
        axes[2, column].set(title="MSE", xlabel="t")
        axes[3, column].set(title="states under Sigma_eta*", xlabel="t")
        axes[1, column].legend(fontsize=7)
        axes[2, column].legend(fontsize=6)
    fig.tight_layout()
    _save(fig, out / FIGURES[1])
    lines += ["", "![Figure 2](fig2_small_topologies.png)"]
    return Section("Figure 2: three small topologies", lines)


# ---------------------------------------------------------------------- Table II
def _table2(runs: Runs, draws: int) -> tuple[Section, list[str], dict[str, str]]:
    """The table, one finding per row, and the ranges of the densest random family."""
    lines = [
        "Paper value / ours. Fixed constructions are compared digit for digit; the paper "
        "gives neither its Ramanujan graph nor its random graphs, so for those the row shows "
        f"our distribution over {draws} seeds (median [5th-95th percentile]) and where the "
        "paper's value falls in it (its percentile). R36(3) is a random 3-regular graph "
        "satisfying the Ramanujan bound (`topologies.ramanujan`), G(36,p) is conditioned on "
        "being connected.",
        "",
        "| network | diameter | eta* | r_0 | r_eta* |",
        "|---|---|---|---|---|",
    ]
    findings = []
    for name in FIXED:
        s = runs.info(name, SPECTRUM)
        ours = (
            s["diameter"],
            s["eta_star"],
            s["rate_sigma0"],
            None if s["eta_star"] == 0 else s["rate_eta_star"],
        )
        paper = PAPER_TABLE_II[name]
        cells, mismatches = [], []
        for k, (p, o) in enumerate(zip(paper, ours, strict=True)):
            match = (
                p == o
                if k == 0
                else (p is None and o is None)
                or (p is not None and o is not None and round(o, 4) == p)
            )
            cells.append(f"{_fmt(p)} / {_fmt(o)}" + ("" if match else " (differs)"))
            if not match:
                mismatches.append(("diameter", "eta*", "r_0", "r_eta*")[k])
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        findings.append(
            f"{name}: "
            + (
                "all four printed values reproduced"
                if not mismatches
                else "differs in " + ", ".join(mismatches)
            )
        )
    dense: dict[str, str] = {}
    for name in RANDOM:
        drawn = runs.info(name, DRAWS)["drawn"]
        columns = {
            "diameter": np.array(drawn["diameter"], dtype=float),
            "eta*": np.array(drawn["eta_star"]),
            "r_0": np.array(drawn["rate_sigma0"]),
            "r_eta*": np.array(drawn["rate_eta_star"]),
        }
        paper = PAPER_TABLE_II[name]
        cells = []
        placed = []
        for k, (label, values) in enumerate(columns.items()):
            p = paper[k] if paper[k] is not None else paper[2]  # '-' means r_eta* = r_0
            lo, med, hi = np.percentile(values, [5, 50, 95])
            rank = _mid_rank(values, p)
            digits = 0 if label == "diameter" else 4
            cells.append(
                f"{_fmt(paper[k])} / {med:.{digits}f} [{lo:.{digits}f}-"
                f"{hi:.{digits}f}], paper at {rank:.0f}%"
            )
            placed.append((label, rank, p, med, digits))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        outside = [
            f"{label} {p:.{d}f} (our median {med:.{d}f})"
            for label, rank, p, med, d in placed
            if rank <= 2.5 or rank >= 97.5
        ]
        if outside:
            findings.append(f"{name}: outside our central 95%: " + "; ".join(outside))
        else:
            findings.append(f"{name}: the paper's values lie inside our central 95%")
        if name == "G(36,0.8)":
            dense = {
                "diameter": _range(columns["diameter"], 0),
                "r_0": _range(columns["r_0"], 2),
            }
    return Section("Table II: the 36-node networks", lines), findings, dense


# ---------------------------------------------------------------------- Figures 3-4
def _figures34(runs: Runs, out: Path) -> Section:
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    lines = [
        f"Cost gap under Sigma_eta* from x(0) = 0 for {ITERATIONS_FIG34} iterations; "
        f"random networks are the seed-{SEED} draw; the gap is computed exactly as "
        "(x - x*)^T L (x - x*), and plots stop at 1e-16, below which it is rounding error. "
        "Iterations until the residual "
        "||2Lx - x~||/||x~|| <= 1e-8, and whether the limit matches the centralized solution "
        "in a common gauge:",
        "",
        "| network | eta* | iterations to 1e-8 | agrees with pinv (common gauge) | gauge offset |",
        "|---|---|---|---|---|",
    ]
    groups = (
        ("Fig. 3: regular networks", (*FIXED, "R36(3)")),
        ("Fig. 4: Erdos-Renyi networks", tuple(k for k in RANDOM if k.startswith("G("))),
    )
    for ax, (title, names) in zip(axes, groups, strict=True):
        for name in names:
            trace = runs.info(name, SIGMA_ETA_FIG34)
            ax.semilogy(trace["steps"], trace["cost_gap"], label=name)
            full = runs(name, SIGMA_ETA_FULL)
            lines.append(
                f"| {name} | {full.info['eta']:.4f} | {full.iterations} | "
                f"{'yes' if full.agree and full.converged else 'no'} | "
                f"{full.gauge_offset:.2e} |"
            )
        ax.set(title=title, xlabel="iteration", ylabel="phi(x(t)) - phi(x*)")
        ax.set_ylim(bottom=ROUNDOFF_FLOOR)
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out / FIGURES[2])
    lines += ["", "![Figures 3-4](fig34_cost_36_nodes.png)"]
    return Section("Figures 3-4: cost under Sigma_eta* on the 36-node networks", lines)


# ---------------------------------------------------------------------- findings
def _findings(runs: Runs, table2: list[str], dense: dict[str, str]) -> Section:
    path3 = runs.info(PATH3, SPECTRUM)
    lines = [
        "- Table I: the closed forms hold to rounding (largest discrepancies above).",
        *[f"- Table II, {entry}." for entry in table2],
        "- The distributed schemes do not converge to Lemma 1's minimum-norm x* on "
        "non-regular graphs, contrary to 'these equilibria are those stated by Lemma 1' "
        "(Sec. III): they keep d^T x(t) = d^T x(0) and reach x* - (d^T x*/1^T d) 1. The "
        "estimates agree with x* in a common gauge (tables above), and the paper's MSE "
        "plateaus at the squared offset.",
        "- Eq. (24)-(25) are stated for any non-complete graph, but the bound they rest on "
        "(Chung, Faber, Manteuffel) is proven for the combinatorial Laplacian, which matches "
        "the normalized one only on regular graphs; on others it can fail: "
        f"the path on 3 nodes has diameter {path3['diameter']}, where eq. (25) gives "
        f"r_eta* >= {path3['diameter_rate_bound']:.2f}, yet r_eta* = "
        f"{path3['rate_eta_star']:.4f}.",
        f"- The paper's G(36, p) rows are not those of Erdos-Renyi G(36, p) graphs: connected "
        f"G(36, 0.8) draws have diameter {dense['diameter']}, where the paper prints "
        f"{PAPER_TABLE_II['G(36,0.8)'][0]}, and r_0 {dense['r_0']}, where the paper prints "
        f"{PAPER_TABLE_II['G(36,0.8)'][2]}. The paper's graphs must be much sparser than the "
        "model it names (its 'p' may denote something else); the rows above quantify the gap.",
        "- The paper speaks of the cost converging to zero; with noisy measurements the "
        "optimum cost is positive, so the figures plot the gap to it.",
    ]
    return Section("Findings", lines)


# ---------------------------------------------------------------------- output
def _document(sections: list[Section], records: Sequence[Record], draws: int, command: str) -> str:
    head = [
        "# Reproduction of the paper's Sections IV-V",
        "",
        f"Generated by `{command}`; do not edit by hand. Fabris, Michieletto, "
        "Cenedese, *On the Distributed Estimation from Relative Measurements: a Graph-Based "
        f"Convergence Analysis*. {len(records)} runs of the sweep `{SWEEP}`, each its own "
        "process.",
        "",
        f"- machines: {describe_machines(records)}",
        *provenance(records),
        f"- seed {SEED}; {draws} draws per random family; every number from "
        "relest_opt's public functions",
        "",
    ]
    body = []
    for section in sections:
        body += [f"## {section.title}", "", *section.lines, ""]
    return "\n".join(head + body)


def _range(values: np.ndarray, digits: int) -> str:
    lo, hi = float(values.min()), float(values.max())
    if round(lo, digits) == round(hi, digits):
        return f"{lo:.{digits}f} in all {values.size} draws"
    return f"{lo:.{digits}f}-{hi:.{digits}f} over {values.size} draws"


def _mid_rank(values: np.ndarray, value: float) -> float:
    """Percentile of ``value`` among ``values``, ties counted half (for discrete data)."""
    below = np.mean(values < value - 1e-12)
    tied = np.mean(np.abs(values - value) <= 1e-12)
    return 100.0 * (below + 0.5 * tied)


def _fmt(value: float | int | None) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:.4f}"


def _save(fig: object, path: Path) -> None:
    plt = pyplot()

    fig.savefig(path, dpi=100, metadata={"Software": None})  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]
