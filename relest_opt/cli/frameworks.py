"""``relest-opt frameworks``: GTSAM, Ceres and g2o beside relest-opt, the sweep definition
``frameworks`` run by the sweep engine, then its report."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "frameworks"
HELP = "GTSAM, Ceres and g2o beside relest-opt: the sweep, then its report"
EXAMPLES = ("relest-opt frameworks --out reports/frameworks",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/frameworks.sqlite")
    arguments.out_folder(parser, "frameworks")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.reports import frameworks

    return helpers.sweep_report(load_definition("frameworks"), args, frameworks.write)
