"""``relest-opt estimators``: the sweep definition ``estimators`` (measurements of the
distributed estimators against the centralized solution) run into a results store by the
sweep engine, then its report (:mod:`relest_opt.reports.estimators`)."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "estimators"
HELP = "distributed estimators: iterations, rates, messages"
DESCRIPTION = (
    "Runs the sweep 'estimators' (about 5 minutes; resumed from the store), then writes the "
    "report. The committed one is regenerated with --out reports/estimators."
)
EXAMPLES = ("relest-opt estimators",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/estimators.sqlite")
    arguments.out_folder(parser, "estimators")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.reports import estimators

    return helpers.sweep_report(load_definition("estimators"), args, estimators.write)
