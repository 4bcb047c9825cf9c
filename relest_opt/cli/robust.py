"""``relest-opt robust``: the robust-estimation report (:mod:`relest_opt.reports.robust`),
run pinned to one BLAS/OpenMP thread."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "robust"
HELP = "robust estimation: error vs outlier fraction, timing vs GTSAM's GNC, detection"
DESCRIPTION = (
    "Writes a report folder (about 6 minutes). The committed one is regenerated with "
    "--out reports/robust."
)
EXAMPLES = ("relest-opt robust",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.out_folder(parser, "robust")


def run(args: argparse.Namespace) -> int:
    from relest_opt.reports import robust

    pinned = helpers.pinned(1, ["robust", "--out", args.out])
    if pinned is not None:
        return pinned
    return helpers.wrote(robust.write(Path(args.out), log=helpers.log))
