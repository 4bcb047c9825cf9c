"""``relest-opt certify``: the sweep definition ``certify`` (the core's error bound against
the true error, and the check's share of the solve, on the hard families at 10^5 and 10^6
nodes) run into a results store by the sweep engine, then its report
(:mod:`relest_opt.reports.certify`)."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "certify"
HELP = "the error bound against the true error, and what the check costs, at 10^5 and 10^6"
DESCRIPTION = (
    "Runs the sweep 'certify' (the fast Laplacian solvers and auto at three accuracy tiers "
    "on the hard families; about 30 minutes; resumed from the store), then writes the "
    "report. The committed one is regenerated with --store reports/certify/results.sqlite "
    "--out reports/certify."
)
EXAMPLES = (
    "relest-opt certify",
    "relest-opt certify --store reports/certify/results.sqlite --out reports/certify",
)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/certify.sqlite")
    arguments.out_folder(parser, "certify")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.reports import certify

    return helpers.sweep_report(load_definition("certify"), args, certify.write)
