"""``relest-opt reproduce``: the paper's Tables I-II and Figures 1-4
(:mod:`relest_opt.reports.paper`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "reproduce"
HELP = "the paper's Tables I-II and Figures 1-4"
EXAMPLES = ("relest-opt reproduce --draws 20",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.out_folder(parser, "paper")
    parser.add_argument(
        "--draws",
        type=arguments.at_least_one,
        default=200,
        help="seeds per random family (default 200)",
    )


def run(args: argparse.Namespace) -> int:
    from relest_opt.reports import paper

    return helpers.wrote(paper.write(Path(args.out), draws=args.draws, log=helpers.log))
