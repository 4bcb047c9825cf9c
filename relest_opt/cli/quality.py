"""``relest-opt quality``: the estimation-quality report (:mod:`relest_opt.reports.quality`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "quality"
HELP = "estimation quality: scaling laws, uncertainty vs GTSAM, estimators vs truth"
DESCRIPTION = (
    "Writes a report folder (about 3 minutes). The committed one is regenerated with "
    "--out reports/quality."
)
EXAMPLES = ("relest-opt quality",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.out_folder(parser, "quality")


def run(args: argparse.Namespace) -> int:
    from relest_opt.reports import quality

    return helpers.wrote(quality.write(Path(args.out), log=helpers.log))
