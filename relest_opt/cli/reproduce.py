"""``relest-opt reproduce``: the paper's Tables I-II and Figures 1-4: the sweep definition
``paper`` run into a results store by the sweep engine, then its report
(:mod:`relest_opt.reports.paper`)."""

from __future__ import annotations

import argparse
from typing import Any

from relest_opt.cli import arguments, helpers

NAME = "reproduce"
HELP = "the paper's Tables I-II and Figures 1-4"
DESCRIPTION = (
    "Runs the sweep 'paper' (35 runs, under a minute; resumed from the store), then writes "
    "the report. The committed one is regenerated with --store reports/paper/results.sqlite "
    "--out reports/paper."
)
EXAMPLES = ("relest-opt reproduce --draws 20",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/paper.sqlite")
    arguments.out_folder(parser, "paper")
    parser.add_argument(
        "--draws",
        type=arguments.at_least_one,
        default=None,
        help="seeds per random family of Table II (default: paper.toml's, 200)",
    )


def run(args: argparse.Namespace) -> int:
    from relest_opt.reports import paper

    return helpers.sweep_report(definition(args.draws), args, paper.write)


def definition(draws: int | None = None) -> Any:
    """The sweep definition ``paper``, every entry checked; ``draws`` replaces the draws per
    random family of its ``spectra`` entries (as given, before the check)."""
    from relest_opt.bench.sweep import parse_definition, read_definition

    data, source = read_definition("paper")
    if draws is not None:
        for entry in data["solvers"]:
            if entry.get("measure") == "spectra" and "draws" in entry.get("options", {}):
                entry["options"] = {**entry["options"], "draws": draws}
    return parse_definition(data, source=source)
