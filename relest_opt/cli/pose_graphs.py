"""``relest-opt pose-graphs``: the sweep definition ``pose-graphs`` (every pose graph that ships
with GTSAM, through relest-opt's pipeline and GTSAM's initialisers, then GTSAM's LM from each)
run into a results store by the sweep engine, then its report
(:mod:`relest_opt.reports.pose_graphs`)."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "pose-graphs"
HELP = "pose graphs end to end beside gtsam.lago, InitializePose3 and GTSAM's LM"
DESCRIPTION = (
    "Runs the sweep 'pose-graphs' (10 runs, a few minutes; resumed from the store; needs "
    "gtsam: pip install -e '.[factor-graphs]'), then writes the report. The committed one is "
    "regenerated with --store reports/pose-graphs/results.sqlite --out reports/pose-graphs."
)
EXAMPLES = ("relest-opt pose-graphs",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/pose-graphs.sqlite")
    arguments.out_folder(parser, "pose-graphs")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.core.extras import need
    from relest_opt.reports import pose_graphs

    need("gtsam", "factor-graphs", "relest-opt pose-graphs")
    return helpers.sweep_report(load_definition("pose-graphs"), args, pose_graphs.write)
