"""``relest-opt report --html``: one self-contained interactive HTML file of a results store.

Plotly's JavaScript is inlined once (no network at view time), then:

- a results table with a filter box (every record: solver, family, n, status, success, times,
  residual, note), filtered as you type, by a few lines of plain JavaScript;
- build + solve time against n, one figure per family, one trace per solver: click a legend
  entry to hide or show it, double-click to isolate it (plotly's legend);
- the performance and data profiles of :mod:`relest_opt.reports.profiles`.

Unsuccessful runs are left out of the time figures (the table has them), so a diverged run
cannot flatten the others.
"""

from __future__ import annotations

import html
import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from relest_opt.bench.environment import results_checksum
from relest_opt.core.extras import need
from relest_opt.core.files import write_whole
from relest_opt.core.record import Record
from relest_opt.reports import profiles
from relest_opt.reports.common import describe_machines

COLUMNS = (
    ("label", "solver"),
    ("family", "family"),
    ("n", "n"),
    ("status", "status"),
    ("success", "success"),
    ("build_time", "build s"),
    ("solve_time", "solve s"),
    ("residual", "residual"),
    ("note", "note"),
)
FILTER = """
<script>
function relestFilter() {
  const words = document.getElementById('filter').value.toLowerCase().split(/\\s+/);
  for (const row of document.querySelectorAll('#results tbody tr')) {
    const text = row.textContent.toLowerCase();
    row.style.display = words.every(w => text.includes(w)) ? '' : 'none';
  }
}
</script>
"""
STYLE = """
<style>
body { font-family: sans-serif; margin: 1.5em; }
table { border-collapse: collapse; font-size: 0.85em; }
td, th { border: 1px solid #ccc; padding: 2px 6px; }
th { background: #eee; position: sticky; top: 0; }
#table-box { max-height: 30em; overflow: auto; }
</style>
"""


def write_html(records: Sequence[Record], path: Path, title: str = "Solver performance") -> Path:
    """Write the interactive report of ``records`` to ``path`` (module text)."""
    need("plotly", "html", "the HTML report")
    import plotly.graph_objects as go
    from plotly.offline import get_plotlyjs

    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        STYLE,
        f"<script type='text/javascript'>{get_plotlyjs()}</script>",
        FILTER,
        "</head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>{len(records)} runs; machines: {html.escape(describe_machines(records))}; "
        f"results checksum {results_checksum(records)}.</p>",
        "<h2>Results</h2>",
        "<p><input id='filter' placeholder='filter: words the row must contain' size='50' "
        "oninput='relestFilter()'></p>",
        _table(records),
    ]
    colour = solver_colours(r.label for r in records)  # one colour per solver, every chart
    for family in dict.fromkeys(r.family for r in records):
        figure = go.Figure()
        runs = [r for r in records if r.family == family and r.success]
        for label in dict.fromkeys(r.label for r in runs):
            points = sorted(
                ((r.n, r.build_time + r.solve_time) for r in runs if r.label == label),
                key=lambda p: p[0],
            )
            figure.add_trace(
                go.Scatter(
                    x=[p[0] for p in points],
                    y=[p[1] for p in points],
                    mode="lines+markers",
                    name=label,
                    line={"color": colour[label]},
                    marker={"color": colour[label]},
                )
            )
        figure.update_layout(
            title=f"{family}: build + solve time against n (successful runs)",
            xaxis={"type": "log", "title": "n"},
            yaxis={"type": "log", "title": "seconds"},
            height=520,
        )
        parts += [f"<h2>{html.escape(family)}</h2>", _div(figure)]
    measured = profiles.profiles(records)
    for name, axis, grid, value in (
        ("Performance profile", "time / fastest time", np.logspace(0, 3, 61), measured.performance),
        ("Data profile", "microseconds per nonzero of L", np.logspace(-1, 4, 61), measured.data),
    ):
        figure = go.Figure()
        for label in profiles.ranked(measured):
            figure.add_trace(
                go.Scatter(
                    x=grid.tolist(),
                    y=[value(label, x) for x in grid],
                    mode="lines",
                    line={"shape": "hv", "color": colour.get(label, "#444444")},
                    name=label,
                )
            )
        figure.update_layout(
            title=name,
            xaxis={"type": "log", "title": axis},
            yaxis={"title": "share of problems", "range": [0, 1.02]},
            height=520,
        )
        parts += [f"<h2>{name}</h2>", _div(figure)]
    parts.append("</body></html>")
    write_whole(path, lambda handle: handle.write("\n".join(parts)))
    return path


# 24 distinguishable colours (plotly's Dark24), then repeated: labels sorted, so a solver keeps
# its colour in every chart of a report and across reports of the same solvers
PALETTE = (
    "#2E91E5", "#E15F99", "#1CA71C", "#FB0D0D", "#DA16FF", "#222A2A", "#B68100", "#750D86",
    "#EB663B", "#511CFB", "#00A08B", "#FB00D1", "#FC0080", "#B2828D", "#6C7C32", "#778AAE",
    "#862A16", "#A777F1", "#620042", "#1616A7", "#DA60CA", "#6C4516", "#0D2A63", "#AF0038",
)  # fmt: skip


def solver_colours(labels: Iterable[str]) -> dict[str, str]:
    """``{label: colour}`` for the labels, sorted, from :data:`PALETTE`."""
    return {label: PALETTE[k % len(PALETTE)] for k, label in enumerate(sorted(set(labels)))}


def _div(figure: object) -> str:
    return figure.to_html(full_html=False, include_plotlyjs=False)  # type: ignore[attr-defined]


def _table(records: Sequence[Record]) -> str:
    head = "".join(f"<th>{html.escape(title)}</th>" for _, title in COLUMNS)
    rows = []
    for record in records:
        cells = []
        for field, _ in COLUMNS:
            value = getattr(record, field)
            if isinstance(value, float):
                value = f"{value:.3g}"
            cells.append(f"<td>{html.escape('' if value is None else str(value))}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return (
        "<div id='table-box'><table id='results'><thead><tr>"
        + head
        + "</tr></thead><tbody>"
        + "".join(rows)
        + "</tbody></table></div>"
        + f"<script>const relestRows = {json.dumps(len(rows))};</script>"
    )
