"""``relest-opt diagnose``: the measurements an estimate suspects (standardized residuals)
and the Hodge decomposition of the residual (docs/design.md, "Robust estimation"); exit 1 when
the estimate did not converge."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from relest_opt.cli import arguments, helpers

NAME = "diagnose"
HELP = "suspected bad measurements and the Hodge decomposition"
EXAMPLES = ("relest-opt diagnose --graph grid:30:30 --outliers 0.2",)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.source(parser)
    arguments.anchors(parser)
    parser.add_argument("--solver", default="gnc", help="the estimate to diagnose (default gnc)")
    parser.add_argument(
        "--threshold",
        type=float,
        default=3.0,
        help="suspect: |residual| above this many noise scales (default 3)",
    )
    parser.add_argument("--top", type=int, default=10, help="suspects to print (default 10)")
    arguments.output(parser, "every measurement's residual")
    arguments.options(parser)
    arguments.simulation(parser)
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from relest_opt.kit.tables import format_table
    from relest_opt.quality.diagnostics import diagnose

    helpers.check_output(args)
    if args.top < 0:
        raise helpers.UsageError(f"--top must be >= 0, got {args.top}")
    problem = helpers.problem_from(args)
    if problem.dim > 1:
        raise helpers.UsageError("diagnose needs scalar states; pick one with --coordinate")
    options = helpers.options_by_solver(args.option, [args.solver])[args.solver]
    found = diagnose(problem, solver=args.solver, threshold=args.threshold, **options)
    if args.output:
        _write_residuals(Path(args.output), problem, found)
    hodge = found.hodge
    summary: dict[str, Any] = {
        "solver": args.solver,
        "status": found.info.get("status"),
        "measurements": problem.n_measurements,
        "noise_scale": found.sigma,
        "threshold": found.threshold,
        "suspects": int(found.suspects.size),
        "triangles": hodge.triangles if hodge else None,
        **({f"{k}_share": v for k, v in hodge.shares.items()} if hodge else {}),
    }
    if problem.outlier_mask is not None:
        score = found.score(problem.outlier_mask)
        summary.update(planted=score.planted, precision=score.precision, recall=score.recall)
    top = found.rows(problem, args.top)
    code = 0 if found.info.get("status") == "converged" else 1
    if args.json:
        helpers.print_json({**summary, "top": top})
        return code
    print(format_table(["quantity", "value"], list(summary.items())))
    if top:
        print()
        print(format_table(list(top[0]), [list(row.values()) for row in top]))
    if code:
        print(f"\nthe estimate did not converge: {found.info.get('message')}", file=sys.stderr)
    return code


def _write_residuals(path: Path, problem: Any, found: Any) -> None:
    """``i,j,value,residual,standardized,suspect``: one row per measurement."""
    flagged = set(found.suspects.tolist())
    rows = (
        [
            problem.nodes[problem.src[k]],
            problem.nodes[problem.dst[k]],
            repr(float(problem.values[k])),
            repr(float(found.residuals[k])),
            repr(float(found.standardized[k])),
            int(k in flagged),
        ]
        for k in range(problem.n_measurements)
    )
    header = ["i", "j", "value", "residual", "standardized", "suspect"]
    helpers.write_rows(path, header, rows)
