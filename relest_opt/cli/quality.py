"""``relest-opt quality``: the sweep definition ``quality`` (scaling laws, the uncertainty
beside GTSAM's Marginals, estimators against the truth) run into a results store by the
sweep engine, then its report (:mod:`relest_opt.reports.quality`)."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "quality"
HELP = "estimation quality: scaling laws, uncertainty vs GTSAM, estimators vs truth"
DESCRIPTION = (
    "Runs the sweep 'quality' (757 runs, about 5 minutes; resumed from the store), then "
    "writes the report. The committed one is regenerated with --store "
    "reports/quality/results.sqlite --out reports/quality."
)
EXAMPLES = ("relest-opt quality",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/quality.sqlite")
    arguments.out_folder(parser, "quality")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.reports import quality

    return helpers.sweep_report(load_definition("quality"), args, quality.write)
