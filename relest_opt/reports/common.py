"""What the report writers share: figures (matplotlib's file-only Agg backend, imported on
first use) and the line that says which machines the records came from."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from relest_opt.bench.environment import describe_machine, results_checksum
from relest_opt.bench.intervals import CONFIDENCE, Interval, fewest_values, pooled
from relest_opt.core.record import Record


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_readme(out: Path, lines: list[str], figures: Sequence[Path]) -> list[Path]:
    """``README.md`` under ``out``: ``lines`` and a Figures section showing ``figures``;
    returns the paths a writer made (the README first)."""
    from relest_opt.core.files import write_whole

    body = [*lines, "## Figures", "", *(f"![{p.stem}]({p.name})" for p in figures), ""]
    readme = out / "README.md"
    write_whole(readme, lambda handle: handle.write("\n".join(body)))
    return [readme, *figures]


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """``rows`` as CSV at ``path`` (the columns in the order first seen), written whole or
    not at all, never through a link (:func:`relest_opt.core.files.write_whole`)."""
    import csv

    from relest_opt.core.files import write_whole

    keys = list(dict.fromkeys(k for r in rows for k in r))

    def write(handle: Any) -> None:
        writer = csv.DictWriter(handle, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)

    write_whole(path, write)


VOLATILE = ("load_average", "commit")  # per run, reported apart by provenance()


def describe_machines(records: Iterable[Record]) -> str:
    """Each distinct machine the records ran on, one description each, ``; ``-separated
    (the load average and commit are reported apart, by :func:`provenance`)."""
    seen = [f"`{host}`: {description}" for host, description in by_machine(records)]
    return "; ".join(seen) or "not recorded"


def by_machine(records: Iterable[Record]) -> dict[tuple[str, str], list[Record]]:
    """The records of each distinct machine, in the order first seen: ``{(host, its
    description without load and commit): records}``; records that kept no machine are
    left out. Two hosts are two machines, and so is one host whose CPU, memory, threads or
    versions changed between runs."""
    groups: dict[tuple[str, str], list[Record]] = {}
    for record in records:
        if record.machine:
            groups.setdefault(machine_key(record), []).append(record)
    return groups


def machine_key(record: Record) -> tuple[str, str]:
    """``(host, description)`` of the machine ``record`` ran on (:func:`by_machine`)."""
    steady = {k: v for k, v in (record.machine or {}).items() if k not in VOLATILE}
    try:
        return str(record.host), describe_machine(steady)
    except (KeyError, TypeError, AssertionError):  # a machine kept in part: its fields as kept
        return str(record.host), ", ".join(f"{k} {v}" for k, v in sorted(steady.items()))


def provenance(records: Sequence[Record]) -> list[str]:
    """Lines stating where the records came from: threads, load, commits and the checksum of
    the results (``bench.environment.results_checksum``)."""
    threads = sorted({r.threads for r in records if r.threads is not None})
    loads = [r.load_average[0] for r in records if r.load_average]
    commits = sorted({str(r.machine.get("commit")) for r in records if r.machine} - {"None"})
    load = f"{min(loads):.2f}-{max(loads):.2f}" if loads else "not recorded"
    return [
        f"- BLAS/OpenMP threads per run: {', '.join(map(str, threads)) or 'not recorded'}; "
        f"1-minute load average at the runs' starts: {load}",
        f"- code: commit {', '.join(commits) or 'not recorded (records from before it was kept)'}",
        f"- results: {len(records)} records, checksum {results_checksum(records)} "
        "(`bench.environment.results_checksum` of the records this report was made from)",
    ]


def file_name(text: str) -> str:
    """``text`` as a safe file-name part: letters, digits, ``.``, ``_`` and ``-`` only, never
    a path (``ring/odd`` -> ``ring_odd``, ``../x`` -> ``_x``)."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", text).lstrip(".")
    return safe or "_"


def family_tables(records: Sequence[Record], memory: bool = False) -> list[str]:
    """One Markdown table per graph family: a row per solver label, a column per size, each
    cell the first run's build + solve time and the core's status (``memory``: and the run's
    peak RSS); where the cell has several seeds or repeats, also the median of the successful
    ones' build + solve with its interval (:mod:`relest_opt.bench.intervals`)."""
    lines: list[str] = []
    for family in dict.fromkeys(r.family for r in records):
        subset = [r for r in records if r.family == family]
        sizes = sorted({r.size for r in subset})
        columns = [f"n={next((r.n for r in subset if r.size == s and r.n), s)}" for s in sizes]
        lines += [f"## {family}", "", "| solver | " + " | ".join(columns) + " |"]
        lines.append("|---" * (len(sizes) + 1) + "|")
        for label in dict.fromkeys(r.label for r in subset):
            cells = [
                _cell([r for r in subset if r.label == label and r.size == s], memory)
                for s in sizes
            ]
            lines.append(f"| `{label}` | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _cell(runs: Sequence[Record], memory: bool) -> str:
    if not runs:
        return ""
    run = runs[0]
    if run.build_time is None:
        note = " ".join(run.note.replace("|", "/").split())[:160]  # one line, no table breaks
        return f"{run.status}" + (f" ({note})" if note else "")
    agree = {True: "", False: ", disagrees", None: ", unchecked (reference too slow)"}[run.agree]
    rss = f", {run.peak_rss_mib:.0f} MiB" if memory and run.peak_rss_mib else ""
    found = pooled([r for r in runs if r.success])
    total = ""  # several seeds or repeats: their median and its interval
    if found is not None and found.count > 1:
        total = f" (build + solve over the successful runs: {found.text()}, {found.over()})"
    return (
        f"{run.build_time:.3g} + {run.solve_time:.3g} s{total}, {run.status}{agree}, "
        f"res {run.residual:.0e}{rss}"
    )


MARKERS = "osD^vP*Xh<>p"
PANEL = 8  # series per panel at most
LINESTYLES = ("-", "--", "-.", ":")


def time_figure(records: Sequence[Record], family: str, path: Path, title: str) -> Path:
    """Build + solve time against n for the successful runs of one family: one series per
    label, in panels of at most ``PANEL`` series (the fastest at the largest size first),
    each series its own colour, marker and line style, shared axes."""
    plt = pyplot()
    wins = [r for r in records if r.family == family and r.success]
    found = median_series(wins)
    series = {
        label: ([n for n, _ in points], [f.median for _, f in points])
        for label, points in found.items()
    }
    order = sorted(series, key=lambda label: (-series[label][0][-1], series[label][1][-1]))
    panels = [order[i : i + PANEL] for i in range(0, len(order), PANEL)] or [[]]
    columns = min(2, len(panels))
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(
        rows, columns, figsize=(6.2 * columns, 4.4 * rows), sharex=True, sharey=True,
        squeeze=False,
    )  # fmt: skip
    colours = plt.get_cmap("tab10").colors
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    for k, (ax, labels) in enumerate(zip(axes.ravel(), panels, strict=False)):
        for j, label in enumerate(labels):
            ns, times = series[label]
            ax.loglog(
                ns,
                times,
                label=label,
                color=colours[j % len(colours)],
                marker=MARKERS[j % len(MARKERS)],
                linestyle=LINESTYLES[j % len(LINESTYLES)],
            )
            bars = [(n, f) for n, f in found[label] if f.low is not None]
            if bars:  # the medians' 95% intervals, where there are enough values
                ax.errorbar(
                    [n for n, _ in bars],
                    [f.median for _, f in bars],
                    yerr=[
                        [f.median - f.low for _, f in bars],
                        [f.high - f.median for _, f in bars],
                    ],
                    fmt="none",
                    ecolor=colours[j % len(colours)],
                    capsize=2,
                    linewidth=1,
                )
        first, last = k * PANEL + 1, k * PANEL + len(labels)
        ranks = f"{first}-{last}" if last > first else f"{first}"
        ax.set_title(f"{title} (fastest at the largest n first: {ranks})", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
        ax.set_xlabel("n (nodes)")
    for row in axes:
        row[0].set_ylabel("build + solve (s), successful runs")
    fig.text(
        0.5, 0.005, f"medians over seeds and repeats; bars: their {CONFIDENCE:.0%} "
        f"confidence intervals (order statistics, at least {fewest_values()} values)",
        ha="center", fontsize=7,
    )  # fmt: skip
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def median_series(runs: Sequence[Record]) -> dict[str, list[tuple[int, Interval]]]:
    """``{label: [(n, median and interval of its runs at n), ...]}``, n ascending: each
    label's build + solve time over its seeds and repeats (:mod:`relest_opt.bench.intervals`;
    the caller picks the runs, e.g. the successful ones)."""
    series: dict[str, list[tuple[int, Interval]]] = {}
    for label in dict.fromkeys(r.label for r in runs):
        by_n: dict[int, list[Record]] = {}
        for r in runs:
            if r.label == label and r.n is not None:
                by_n.setdefault(int(r.n), []).append(r)
        points = [(n, pooled(by_n[n])) for n in sorted(by_n)]
        series[label] = [(n, f) for n, f in points if f is not None]
    return series
