"""``relest-opt report --history STORE [STORE ...]``: time across commits, as asv shows it.

The records of every store given are pooled and grouped by the commit they ran on (the
``commit`` their machine kept; records without one are left out, and counted) and by the
machine (:func:`relest_opt.reports.common.by_machine`: two hosts, or one host whose CPU,
memory, threads or versions changed, are two machines, never averaged together). Commits are
ordered by the time of their first finished run (the records keep no git order, and a report
runs no process to ask git for one).

One question per table and figure: *how did the build + solve time of each solver on this
family at this size move from commit to commit, on each machine?* One table and one figure
per (family, n); a row and a line per (solver, machine), a point per commit: the median of
the successful runs' repeats over their seeds, with the 95% interval of
:mod:`relest_opt.bench.intervals` (none with fewer than 6 values, which the table says). A
solver keeps its colour in every figure (:func:`relest_opt.reports.html.solver_colours`), a
machine its marker and line style. ``history.html`` (``--html``, plotly inline) has the same
figures, interactive, and the environment of each machine as the runs kept it.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from relest_opt.bench.environment import results_checksum
from relest_opt.bench.intervals import CONFIDENCE, Interval, fewest_values, pooled
from relest_opt.core.errors import RelestError
from relest_opt.core.files import write_whole
from relest_opt.core.record import Record
from relest_opt.reports.common import by_machine, file_name, pyplot, write_readme
from relest_opt.reports.html import (
    PALETTE,
    STYLE,
    environment,
    median_trace,
    solver_colours,
)

MARKERS = "osD^vP*Xh<>p"
LINESTYLES = ("-", "--", "-.", ":")
SYMBOLS = ("circle", "square", "diamond", "triangle-up", "triangle-down", "cross", "star", "x")
DASHES = ("solid", "dash", "dot", "dashdot")


@dataclass(frozen=True)
class History:
    """What the report shows, from the stores' records (module text)."""

    commits: list[str]  # in order, first run first
    first_run: dict[str, str]  # commit: when its first run finished
    machines: dict[str, str]  # short name: description
    machine_of: dict[int, str]  # id(record): short machine name
    records: list[Record]  # those with a commit and a machine
    left_out: int  # records without a commit (or machine) or n

    def commit(self, record: Record) -> str:
        return str((record.machine or {})["commit"])

    def on(self, commit: str) -> list[Record]:
        return [r for r in self.records if self.commit(r) == commit]

    def units(self) -> list[tuple[str, int]]:
        """``(family, n)`` of every table and figure, families in the order first seen."""
        families = list(dict.fromkeys(r.family for r in self.records))
        found = {(r.family, int(r.n)) for r in self.records if r.n is not None}
        return sorted(found, key=lambda unit: (families.index(unit[0]), unit[1]))

    def series(self, family: str, n: int) -> dict[tuple[str, str], dict[str, list[Record]]]:
        """``{(solver label, machine): {commit: its runs}}`` at one (family, n)."""
        found: dict[tuple[str, str], dict[str, list[Record]]] = {}
        for r in self.records:
            if r.family == family and r.n == n:
                line = found.setdefault((r.label, self.machine_of[id(r)]), {})
                line.setdefault(self.commit(r), []).append(r)
        return dict(sorted(found.items()))


def gather(stores: Sequence[tuple[str, Sequence[Record]]]) -> History:
    """The history of the stores' records, ``[(store path, its records), ...]``; a
    :class:`RelestError` when they hold nothing to show or share no solver."""
    for path, records in stores:
        if not records:
            raise RelestError(f"{path} holds no runs; run relest-opt bench first")
    if len(stores) > 1:
        labels = [{r.label for r in records} for _, records in stores]
        if not set.intersection(*labels):
            held = "; ".join(
                f"{path}: {', '.join(sorted(found)[:6])}{', ...' if len(found) > 6 else ''}"
                for (path, _), found in zip(stores, labels, strict=True)
            )
            raise RelestError(f"the stores share no solver, so no line spans them ({held})")
    every = [r for _, records in stores for r in records]
    kept = [r for r in every if r.machine and r.machine.get("commit") and r.n is not None]
    if not kept:
        raise RelestError(
            "no run in these stores kept the commit it ran on (records from before commits "
            "were kept), so there is no history to show"
        )
    machines: dict[str, str] = {}
    machine_of: dict[int, str] = {}
    for (host, description), runs in by_machine(kept).items():
        name = host if host not in machines else f"{host} #{_count(machines, host) + 1}"
        machines[name] = description
        for r in runs:
            machine_of[id(r)] = name
    first: dict[str, datetime | None] = {}
    for r in kept:
        commit, when = str(r.machine["commit"]), _when(r.finished_at)  # type: ignore[index]
        if commit not in first or (when and (first[commit] is None or when < first[commit])):
            first[commit] = when
    order = sorted(first, key=lambda c: (first[c] is None, first[c] or datetime.max, c))
    return History(
        commits=order,
        first_run={c: first[c].isoformat(sep=" ") if first[c] else "not recorded" for c in order},
        machines=machines,
        machine_of=machine_of,
        records=kept,
        left_out=len(every) - len(kept),
    )


def _when(text: str | None) -> datetime | None:
    """A record's ``finished_at`` in UTC (None where absent or unreadable)."""
    try:
        found = datetime.strptime(text or "", "%Y-%m-%dT%H:%M:%S%z")
    except ValueError:
        return None
    return found.astimezone(timezone.utc).replace(tzinfo=None)


# ---------------------------------------------------------------------- writing
def write(
    out: Path, stores: Sequence[tuple[str, Sequence[Record]]], *, html_file: bool = False
) -> list[Path]:
    """``README.md`` (a table per family and size) and a PNG figure of each under ``out``,
    and ``history.html`` with ``html_file``; returns the paths written (module text)."""
    history = gather(stores)
    out.mkdir(parents=True, exist_ok=True)
    figures = [_figure(history, family, n, out) for family, n in history.units()]
    lines = _header(history, stores)
    for family, n in history.units():
        lines += _table(history, family, n)
    paths = write_readme(out, lines, figures)
    if html_file:
        paths.append(_html(history, out / "history.html"))
    return paths


def _header(history: History, stores: Sequence[tuple[str, Sequence[Record]]]) -> list[str]:
    names = " ".join(path for path, _ in stores)
    lines = [
        "# Time across commits",
        "",
        f"Generated by `relest-opt report --history {names}`; do not edit by hand. "
        f"{len(history.records)} runs on {len(history.commits)} commit(s) and "
        f"{len(history.machines)} machine(s)"
        + (
            f"; {history.left_out} run(s) without a commit or size left out"
            if history.left_out
            else ""
        )
        + f"; results checksum {results_checksum(history.records)}.",
        "",
        "Each table and figure answers one question: how did the build + solve time of each "
        "solver on one family at one size move from commit to commit, on each machine? A row "
        "(a line) per solver and machine: machines are kept apart, never averaged together. "
        "A cell (a point): the median of the successful runs' repeats pooled over their seeds, "
        f"and in brackets its {CONFIDENCE:.0%} confidence interval (distribution-free, from "
        f"order statistics: `relest_opt.bench.intervals`), given where the cell has at least "
        f"{fewest_values()} values; the count follows in parentheses. A status instead of a "
        "time: no run of that cell succeeded. `last / first`: the ratio of the medians at the "
        "row's last and first commits.",
        "",
        "## Commits, first run first",
        "",
        "| # | commit | first run finished (UTC) | machines |",
        "|---|---|---|---|",
    ]
    for k, commit in enumerate(history.commits, 1):
        on = sorted({history.machine_of[id(r)] for r in history.on(commit)})
        lines.append(f"| {k} | `{commit}` | {history.first_run[commit]} | {', '.join(on)} |")
    lines += ["", "## Machines", ""]
    lines += [f"- `{name}`: {description}" for name, description in history.machines.items()]
    return [*lines, ""]


def _cell(runs: Sequence[Record]) -> tuple[str, Interval | None]:
    found = pooled([r for r in runs if r.success])
    if found is None:
        return str(runs[0].status), None
    return f"{found.text()} ({found.count})", found


def _table(history: History, family: str, n: int) -> list[str]:
    series = history.series(family, n)
    commits = [c for c in history.commits if any(c in line for line in series.values())]
    lines = [
        f"## {family}, n={n}: build + solve time (s) per commit",
        "",
        "| solver | machine | " + " | ".join(f"`{c}`" for c in commits) + " | last / first |",
        "|---" * (len(commits) + 3) + "|",
    ]
    for (label, machine), line in series.items():
        cells, medians = [], []
        for commit in commits:
            text, found = _cell(line[commit]) if commit in line else ("", None)
            cells.append(text)
            if found is not None:
                medians.append(found.median)
        change = f"{medians[-1] / medians[0]:.2f}" if len(medians) > 1 and medians[0] > 0 else "-"
        lines.append(f"| `{label}` | `{machine}` | " + " | ".join(cells) + f" | {change} |")
    return [*lines, ""]


def _points(line: dict[str, list[Record]], commits: Sequence[str]) -> list[tuple[int, Interval]]:
    """``(commit's place, interval)`` of the commits with a successful run."""
    found = [(k, pooled([r for r in line.get(c, []) if r.success])) for k, c in enumerate(commits)]
    return [(k, f) for k, f in found if f is not None]


def _figure(history: History, family: str, n: int, out: Path) -> Path:
    plt = pyplot()
    series = history.series(family, n)
    commits = [c for c in history.commits if any(c in line for line in series.values())]
    colour = solver_colours(label for label, _ in series)
    machines = list(history.machines)
    fig, ax = plt.subplots(figsize=(7.5 + 0.25 * len(commits), 4.6))
    for (label, machine), line in series.items():
        points = _points(line, commits)
        if not points:
            continue
        k = machines.index(machine)
        low = [f.median - (f.low if f.low is not None else f.median) for _, f in points]
        high = [(f.high if f.high is not None else f.median) - f.median for _, f in points]
        ax.errorbar(
            [x for x, _ in points],
            [f.median for _, f in points],
            yerr=[low, high],
            label=f"{label} on {machine}",
            color=colour[label],
            marker=MARKERS[k % len(MARKERS)],
            linestyle=LINESTYLES[k % len(LINESTYLES)],
            capsize=2,
        )
    ax.set_yscale("log")
    ax.set_xticks(range(len(commits)), [c[:12] for c in commits], rotation=30, fontsize=7)
    ax.set_xlabel("commit (first run first)")
    ax.set_ylabel("build + solve (s), successful runs")
    ax.set_title(
        f"{family}, n={n}: time per commit, one line per solver and machine\n"
        f"(medians over seeds and repeats; bars: {CONFIDENCE:.0%} intervals)",
        fontsize=9,
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    path = out / f"history_{file_name(family)}_{n}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _html(history: History, path: Path) -> Path:
    from relest_opt.core.extras import need

    need("plotly", "html", "report --history --html")
    import plotly.graph_objects as go
    from plotly.offline import get_plotlyjs

    title = "Time across commits"
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{title}</title>",
        STYLE,
        f"<script type='text/javascript'>{get_plotlyjs()}</script>",
        "</head><body>",
        f"<h1>{title}</h1>",
        f"<p>{len(history.records)} runs on {len(history.commits)} commit(s) and "
        f"{len(history.machines)} machine(s), one line per solver and machine (a solver's "
        "colour, a machine's marker and dash); points: medians over seeds and repeats, bars "
        f"their {CONFIDENCE:.0%} intervals where there are at least {fewest_values()} "
        "values. Click a legend entry to hide it, double-click to isolate it.</p>",
    ]
    every = solver_colours(r.label for r in history.records)
    machines = list(history.machines)
    for family, n in history.units():
        series = history.series(family, n)
        commits = [c for c in history.commits if any(c in line for line in series.values())]
        figure = go.Figure()
        for (label, machine), line in series.items():
            points = [(commits[k], f) for k, f in _points(line, commits)]
            if not points:
                continue
            k = machines.index(machine)
            figure.add_trace(
                median_trace(
                    go, points, f"{label} on {machine}", every.get(label, PALETTE[0]),
                    legendgroup=label,
                    line={"dash": DASHES[k % len(DASHES)]},
                    marker={"symbol": SYMBOLS[k % len(SYMBOLS)], "size": 8},
                )
            )  # fmt: skip
        figure.update_layout(
            title=f"{family}, n={n}: build + solve time per commit",
            xaxis={"type": "category", "title": "commit (first run first)",
                   "categoryorder": "array", "categoryarray": commits},
            yaxis={"type": "log", "title": "seconds"},
            height=520,
        )  # fmt: skip
        parts += [
            f"<h2>{html.escape(family)}, n={n}</h2>",
            figure.to_html(full_html=False, include_plotlyjs=False),
        ]
    parts += environment(history.records)
    parts.append("</body></html>")
    write_whole(path, lambda handle: handle.write("\n".join(parts)))
    return path


def _count(machines: dict[str, str], host: str) -> int:
    return sum(name == host or name.startswith(f"{host} #") for name in machines)
