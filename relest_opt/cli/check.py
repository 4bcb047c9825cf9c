"""``relest-opt check SOLVER...``: the conformance kit on each named solver; exit 1 when any
check failed."""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

from relest_opt.cli import arguments, helpers

NAME = "check"
HELP = "run the conformance kit on solvers; exit 1 if a check fails"
DESCRIPTION = (
    "The battery every built-in solver passes (agreement with the optimum on regular, "
    "non-regular, weighted, one-way and labelled problems, option checks, determinism, ...), at "
    "the solver's conformance options unless -o gives others."
)
EXAMPLES = ("relest-opt check pinv", "relest-opt check my_package.solver:Minres")


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "names",
        nargs="+",
        metavar="SOLVER",
        help="registered names, or package.module:Class for a class not yet registered",
    )
    arguments.options(parser)
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.runner import resolve_solver
    from relest_opt.core.registry import get_solver
    from relest_opt.kit import check_solver

    try:  # every name resolved before the first check runs
        solvers = [get_solver(n) if ":" not in n else resolve_solver(n) for n in args.names]
    except (ImportError, AttributeError) as exc:
        raise helpers.UsageError(f"cannot import the solver to check: {exc}") from None
    options = helpers.options_by_solver(args.option, args.names)
    reports = []
    for name, solver in zip(args.names, solvers, strict=True):
        if not args.json:
            print(f"checking {name} ...", file=sys.stderr, flush=True)
        given = options[name] or None  # none given: the solver's conformance options
        reports.append(check_solver(solver, given, raise_on_failure=False))
    if args.json:
        results = [
            {"solver": r.solver, "passed": r.passed, "results": [asdict(c) for c in r.results]}
            for r in reports
        ]
        helpers.print_json({"passed": all(r.passed for r in reports), "reports": results})
    else:
        for report in reports:
            print(report)
            names = ", ".join(r.name for r in report.failures)
            verdict = f"FAILED: {names}" if not report.passed else "all checks passed"
            print(f"{report.solver}: {verdict}\n")
    return 0 if all(r.passed for r in reports) else 1
