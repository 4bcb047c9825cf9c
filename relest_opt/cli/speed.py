"""``relest-opt speed``: speed ratios against direct package calls, measured side by side in
one process pinned to ``--threads`` (:mod:`relest_opt.bench.speed`), into a results store."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "speed"
HELP = "speed ratios at 10^6 nodes, side by side, into a store"
EXAMPLES = (
    "relest-opt speed --grid-side 100 --expander-n 10000",
    "relest-opt speed --graph ba:100000:2 --graph delaunay:100000 --store hard.sqlite",
    "relest-opt speed --graph rgg:1000000:8 --methods auto,approx-chol-cg,approx-chol "
    "--sections exact,user",
)


def register(parser: argparse.ArgumentParser) -> None:
    arguments.store(parser)
    parser.add_argument("--grid-side", type=int, default=1000, help="grid side")
    parser.add_argument("--expander-n", type=int, default=10**6, help="random 4-regular graph size")
    parser.add_argument(
        "--steps", type=int, default=10**4, help="distributed steps for the memory run"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="interleaved repetitions; medians are reported"
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="BLAS/OpenMP threads the timings are pinned to"
    )
    parser.add_argument(
        "--graph",
        action="append",
        metavar="SPEC",
        help="measure these graphs instead of the grid and the expander (repeatable)",
    )
    parser.add_argument(
        "--methods",
        metavar="NAMES",
        help="comma-separated solvers and direct calls to time (default all: auto, apxchol-pcg, "
        "approx-chol-cg, amg-cg, cg, pyamg, approx-chol, apxchol, jacobi-cg, superlu)",
    )
    parser.add_argument(
        "--sections",
        metavar="NAMES",
        help="comma-separated measurements to make (default all: exact, user, build, steps, "
        "setup, memory; user and build need exact)",
    )


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.speed import check_subset, measure_speed
    from relest_opt.bench.store import ResultStore
    from relest_opt.graphs.specs import parse_spec
    from relest_opt.kit.tables import format_table

    if args.threads < 1 or args.repeats < 1:
        raise helpers.UsageError(
            f"--threads and --repeats must be >= 1, got {args.threads} and {args.repeats}"
        )
    methods = _names(args.methods)
    sections = _names(args.sections)
    check_subset(methods, sections)  # refused before any measurement
    for spec in args.graph or []:
        parse_spec(spec)  # a bad spec is refused before any measurement
    pinned = helpers.pinned(args.threads, [*_command(args), "--threads", str(args.threads)])
    if pinned is not None:
        return pinned
    store = ResultStore(args.store)
    results = measure_speed(
        store,
        graphs=args.graph,
        grid_side=args.grid_side,
        expander_n=args.expander_n,
        steps=args.steps,
        repeats=args.repeats,
        methods=methods,
        sections=sections,
        log=helpers.log,
    )
    for result in results:
        print(f"\n{result['title']} ({result['machine']})")
        print(format_table(result["columns"], result["rows"]))
    print(f"\nstored in {store.path}; relest-opt report --store {store.path} writes the report")
    return 0


def _names(text: str | None) -> list[str] | None:
    return [name.strip() for name in text.split(",")] if text else None


def _command(args: argparse.Namespace) -> list[str]:
    """This command's arguments, to run it again pinned."""
    command = ["speed", "--store", args.store, "--grid-side", str(args.grid_side)]
    command += ["--expander-n", str(args.expander_n), "--steps", str(args.steps)]
    command += ["--repeats", str(args.repeats)]
    command += ["--methods", args.methods] if args.methods else []
    command += ["--sections", args.sections] if args.sections else []
    for spec in args.graph or []:
        command += ["--graph", spec]
    return command
