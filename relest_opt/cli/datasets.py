"""``relest-opt datasets``: the data sets shipped inside installed packages."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "datasets"
HELP = "the data sets shipped with installed packages"
EXAMPLES = ("relest-opt datasets",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from relest_opt import datasets
    from relest_opt.kit.tables import format_table

    reasons = datasets.available()
    rows = [
        [d.name, reasons[d.name] is None, d.description, f"{d.file} ({d.licence})"]
        for d in map(datasets.info, datasets.names())
    ]
    if args.json:
        keys = ("name", "available", "description", "source")
        helpers.print_json({"datasets": [dict(zip(keys, row, strict=True)) for row in rows]})
        return 0
    print(format_table(["data set", "available", "what", "source (licence)"], rows))
    return 0
