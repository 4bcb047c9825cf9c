"""``relest-opt robust``: the sweep definition ``robust`` (least squares and the robust solvers
against the outlier fraction, the 20% case, time per solve, detection) run into a results
store by the sweep engine, then its report (:mod:`relest_opt.reports.robust`). Runs are
pinned to one BLAS/OpenMP thread (the definition's ``threads``)."""

from __future__ import annotations

import argparse
from typing import Any

from relest_opt.cli import arguments, helpers

NAME = "robust"
HELP = "robust estimation: error vs outlier fraction, timing vs GTSAM's GNC, detection"
DESCRIPTION = (
    "Runs the sweep 'robust' (445 runs, about 12 minutes; resumed from the store), then "
    "writes the report. Entries whose solver is not installed here (GTSAM, Ceres, CVXPY) are "
    "left out, as the report left them out when it ran its own solves. The committed one is "
    "regenerated with --store reports/robust/results.sqlite --out reports/robust."
)
EXAMPLES = ("relest-opt robust",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser, f"{arguments.OUTPUT}/robust.sqlite")
    arguments.out_folder(parser, "robust")


def run(args: argparse.Namespace) -> int:
    from relest_opt.reports import robust

    return helpers.sweep_report(definition(), args, robust.write)


def definition() -> Any:
    """The sweep definition ``robust`` without the entries whose solver is not installed
    here (each left out is said on stderr), every other entry checked."""
    import relest_opt as ro
    from relest_opt.bench.sweep import parse_definition, read_definition

    data, source = read_definition("robust")
    here = set(ro.available_solvers())
    kept = [entry for entry in data["solvers"] if entry.get("name", "") in here]
    for entry in data["solvers"]:
        if entry not in kept:
            helpers.log(f"robust: {entry['label']} left out ({entry['name']} not installed)")
    return parse_definition({**data, "solvers": kept}, source=source)
