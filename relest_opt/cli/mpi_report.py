"""``relest-opt mpi-report``: the sweep definition ``mpi`` (a step's cost and a rank's memory
over 1, 2 and 4 MPI ranks, cg solved and certified over the ranks up to 1.6 x 10^7 nodes, each
run starting its own ``mpiexec``, and MPI's ping-pong) run into a results store by the sweep
engine, then its report (:mod:`relest_opt.reports.mpi`)."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "mpi-report"
HELP = "MPI: cost per step and memory per rank on 1, 2, 4 ranks, a certified solve, a model"
DESCRIPTION = (
    "Runs the sweep 'mpi' (20 runs, about an hour and a half on 2 cores, most of it the cg "
    "solve on a 4000 x 4000 grid; resumed from the store), then writes the report. The "
    "committed one is regenerated with --store reports/mpi/results.sqlite --out reports/mpi."
)
EXAMPLES = ("relest-opt mpi-report",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/mpi.sqlite")
    arguments.out_folder(parser, "mpi")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.reports import mpi

    return helpers.sweep_report(load_definition("mpi"), args, mpi.write)
