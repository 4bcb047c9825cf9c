"""``relest-opt mpi-report``: the sweep definition ``mpi`` (a step's cost over 1 and 2 MPI
ranks, each run starting its own ``mpiexec``, and MPI's ping-pong) run into a results store by
the sweep engine, then its report (:mod:`relest_opt.reports.mpi`)."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "mpi-report"
HELP = "MPI: cost per step on 1 and 2 ranks, ping-pong, a model for clusters"
DESCRIPTION = (
    "Runs the sweep 'mpi' (9 runs, about 2.5 minutes; resumed from the store), then writes "
    "the report. The committed one is regenerated with --store reports/mpi/results.sqlite "
    "--out reports/mpi."
)
EXAMPLES = ("relest-opt mpi-report",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/mpi.sqlite")
    arguments.out_folder(parser, "mpi")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.reports import mpi

    return helpers.sweep_report(load_definition("mpi"), args, mpi.write)
