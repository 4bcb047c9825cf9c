"""``relest-opt estimators``: the distributed estimators' report
(:mod:`relest_opt.reports.estimators`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "estimators"
HELP = "distributed estimators: iterations, rates, messages"
EXAMPLES = ("relest-opt estimators",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.out_folder(parser, "estimators")


def run(args: argparse.Namespace) -> int:
    from relest_opt.reports import estimators

    return helpers.wrote(estimators.write(Path(args.out), log=helpers.log))
