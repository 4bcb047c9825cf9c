"""``relest-opt uncertainty``: each node's error variance (Sec. "Anchors and uncertainty" of
docs/design.md), exact by selected inversion or estimated with standard errors."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "uncertainty"
HELP = "each node's error variance (and its standard error)"
EXAMPLES = ("relest-opt uncertainty --graph grid:30:30",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.source(parser)
    arguments.anchors(parser)
    parser.add_argument(
        "--method",
        choices=("exact", "estimate"),
        default="exact",
        help="exact: selected inversion; estimate: randomized, with standard errors",
    )
    parser.add_argument("--probes", type=int, default=200, help="estimate: random probes")
    arguments.output(parser, "node,variance[,standard_error]")
    arguments.simulation(parser)
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from relest_opt.kit.tables import format_table
    from relest_opt.quality.uncertainty import uncertainty

    helpers.check_output(args)
    problem = helpers.problem_from(args)
    result = uncertainty(problem, args.method, probes=args.probes, seed=args.seed)
    if args.output:
        columns = [problem.nodes, (repr(float(v)) for v in result.variance)]
        header = ["node", "variance"]
        if result.error is not None:
            columns.append(repr(float(v)) for v in result.error)
            header.append("standard_error")
        helpers.write_rows(Path(args.output), header, zip(*columns, strict=True))
    summary = {
        "n": problem.n,
        "method": result.method,
        "gauge": result.gauge,
        "anchors": len(result.anchors),
        "seconds": result.seconds,
        "variance_min": float(result.variance.min()),
        "variance_median": float(np.median(result.variance)),
        "variance_max": float(result.variance.max()),
        "largest_at": problem.nodes[int(np.argmax(result.variance))],
    }
    if args.json:
        helpers.print_json(summary)
    else:
        print(format_table(["quantity", "value"], list(summary.items())))
    return 0
