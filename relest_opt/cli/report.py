"""``relest-opt report``: the performance report (Markdown, PNG, optionally one HTML file)
of the records in a results store; with ``--history STORE [STORE ...]``, the time of each
solver and family across commits, one line per machine (:mod:`relest_opt.reports.history`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "report"
HELP = "performance report (Markdown, PNG) from a results store"
EXAMPLES = (
    f"relest-opt report --store {arguments.STORE} --html",
    "relest-opt report --history old.sqlite new.sqlite --html",
)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser)
    arguments.json_flag(parser)
    parser.add_argument("--sweep", help="only this sweep's runs (default: all)")
    arguments.out_folder(parser, "performance")
    parser.add_argument(
        "--html",
        action="store_true",
        help="also write report.html: one self-contained interactive file (plotly, inline); "
        "with --history, history.html",
    )
    parser.add_argument(
        "--history",
        nargs="+",
        metavar="STORE",
        help="instead of one store's report: the time per solver and family across the "
        "commits the runs of these stores ran on, one line per machine (README.md and a "
        f"figure per family and size, under {arguments.OUTPUT}/history unless --out)",
    )


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.store import ResultStore
    from relest_opt.reports import performance

    if args.history:
        return _history(args)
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


def _history(args: argparse.Namespace) -> int:
    from relest_opt.bench.store import ResultStore
    from relest_opt.reports import history

    for path in args.history:  # every store checked before anything is read or written
        if not Path(path).is_file():
            raise helpers.UsageError(f"no results store at {path}; run relest-opt bench first")
    if args.html:
        from relest_opt.core.extras import need

        need("plotly", "html", "report --history --html")
    stores = []
    for path in args.history:
        store = ResultStore(path)
        stores.append((path, store.records(args.sweep)))
        helpers.unreadable(store)
        store.close()
    out = Path(args.out)
    if args.out == f"{arguments.OUTPUT}/performance":  # the default: not the report's folder
        out = Path(arguments.OUTPUT) / "history"
    paths = history.write(out, stores, html_file=args.html)
    if args.json:
        helpers.print_json(
            {
                "stores": list(args.history),
                "records": sum(len(records) for _, records in stores),
                "written": [str(p) for p in paths],
            }
        )
        return 0
    return helpers.wrote(paths)
