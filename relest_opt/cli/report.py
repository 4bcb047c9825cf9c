"""``relest-opt report``: the performance report (Markdown, PNG, optionally one HTML file)
of the records in a results store."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "report"
HELP = "performance report (Markdown, PNG) from a results store"
EXAMPLES = (f"relest-opt report --store {arguments.STORE} --html",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser)
    arguments.json_flag(parser)
    parser.add_argument("--sweep", help="only this sweep's runs (default: all)")
    arguments.out_folder(parser, "performance")
    parser.add_argument(
        "--html",
        action="store_true",
        help="also write report.html: one self-contained interactive file (plotly, inline)",
    )


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.store import ResultStore
    from relest_opt.reports import performance

    if not Path(args.store).exists():
        raise helpers.UsageError(f"no results store at {args.store}; run relest-opt bench first")
    if args.html:  # before anything is written
        from relest_opt.core.extras import need

        need("plotly", "html", "report --html")
    store = ResultStore(args.store)
    paths = performance.write(Path(args.out), store, sweep=args.sweep)
    helpers.unreadable(store)
    if args.html:
        from relest_opt.reports.html import write_html

        paths.append(write_html(store.records(args.sweep), Path(args.out) / "report.html"))
    if args.json:
        records = store.records(args.sweep)
        helpers.print_json(
            {
                "store": str(args.store),
                "records": len(records),
                "succeeded": sum(r.success for r in records),
                "unreadable": store.unreadable,
                "unverified": len(store.unverified(args.sweep)),
                "written": [str(p) for p in paths],
            }
        )
        return 0
    return helpers.wrote(paths)
