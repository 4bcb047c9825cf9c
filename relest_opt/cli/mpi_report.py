"""``relest-opt mpi-report``: the MPI report (:mod:`relest_opt.reports.mpi`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "mpi-report"
HELP = "MPI: cost per step on 1 and 2 ranks, ping-pong, a model for clusters"
DESCRIPTION = (
    "Writes a report folder (about 1 minute). The committed one is regenerated with "
    "--out reports/mpi."
)
EXAMPLES = ("relest-opt mpi-report",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.out_folder(parser, "mpi")


def run(args: argparse.Namespace) -> int:
    from relest_opt.reports import mpi

    return helpers.wrote(mpi.write(Path(args.out), log=helpers.log))
