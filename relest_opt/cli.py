"""The ``relest-opt`` command line: solvers, spectral, solve, compare, scaling, bench, speed,
report, estimators, reproduce.

Every command prints a plain aligned table, or JSON with ``--json``. Bad input ends with a
one-line ``error: ...`` and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from relest_opt.compare import compare, describe_problem
from relest_opt.environment import describe_machine, machine_info
from relest_opt.errors import InvalidProblem, RelestError
from relest_opt.options import parse_assignments
from relest_opt.problem import Problem
from relest_opt.solver import registry, solve
from relest_opt.spectral import spectral_summary
from relest_opt.tables import format_table
from relest_opt.topologies import FAMILIES, from_spec, spec_usage

DEFAULT_GRAPHS = (
    "ring:36",
    "er:36:0.2:seed=3",
    "paper-regular8",
    "paper-bipartite5",
    "paper-small-world7",
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return int(args.command(args) or 0)
    except RelestError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


# ---------------------------------------------------------------------- commands
def cmd_solvers(args: argparse.Namespace) -> int:
    rows = []
    for name, info in registry().items():
        summary = info.solver.summary if info.solver is not None else ""
        backend = ""
        if info.solver is not None:
            backend = f"{info.solver.backend} {info.solver.backend_version()}"
        rows.append(
            {
                "name": name,
                "available": info.available,
                "backend": backend,
                "summary": summary,
                "reason": info.reason or "",
            }
        )
    if args.json:
        _print_json({"solvers": rows})
        return 0
    print(
        format_table(
            ["solver", "available", "backend", "summary / reason"],
            [[r["name"], r["available"], r["backend"], r["reason"] or r["summary"]] for r in rows],
        )
    )
    return 0


def cmd_spectral(args: argparse.Namespace) -> int:
    graph = from_spec(args.graph)
    summary = spectral_summary(graph, method=args.method)
    if args.json:
        _print_json({"graph": args.graph, **summary.as_dict()})
        return 0
    print(f"graph {args.graph}")
    print(format_table(["quantity", "value"], list(summary.as_dict().items()), digits=10))
    return 0


def cmd_solve(args: argparse.Namespace) -> int:
    problem = _problem(args.graph, args)
    sol = solve(problem, args.solver, **parse_assignments(args.option))
    record = {
        "problem": describe_problem(problem),
        "solver": sol.solver,
        "status": str(sol.status),
        "converged": sol.converged,
        "residual": sol.residual,
        "iterations": sol.iterations,
        "build_time": sol.build_time,
        "solve_time": sol.solve_time,
        "backend": sol.backend,
        "backend_version": sol.backend_version,
        "backend_status": sol.backend_status,
        "gauge": sol.gauge,
        "message": sol.message,
        "info": dict(sol.info),
        "x": problem.states_by_label(sol.x) if args.states else None,
    }
    if args.json:
        _print_json(record)
        return 0
    shown = {k: v for k, v in record.items() if k not in ("problem", "info", "x")}
    print(_problem_line(describe_problem(problem)))
    print(format_table(["field", "value"], list(shown.items())))
    if args.states:
        print()
        print(format_table(["node", "x"], list(record["x"].items())))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    specs = args.graph or list(DEFAULT_GRAPHS)
    options = {}
    for entry in args.option:
        solver, sep, rest = entry.partition(".")
        if not sep:
            raise InvalidProblem(
                f"compare options are written SOLVER.KEY=VALUE (e.g. sigma-eta.max_iter=500), "
                f"got {entry!r}"
            )
        options.setdefault(solver, {}).update(parse_assignments([rest]))
    solvers = args.solver or None
    results = [
        compare(_problem(spec, args), solvers, reference=args.reference, options=options)
        for spec in specs
    ]
    machine = machine_info()
    if args.json:
        _print_json({"machine": machine, "comparisons": [r.as_dict() for r in results]})
        return 0
    print(f"machine: {describe_machine(machine)}")
    for result in results:
        p = result.problem
        print()
        print(f"{_problem_line(p)}; reference: {result.reference}")
        print(
            format_table(
                [
                    "solver",
                    "status",
                    "agree",
                    "max|diff|",
                    "gauge offset",
                    "residual",
                    "iters",
                    "build s",
                    "solve s",
                    "note",
                ],
                [
                    [
                        r.solver,
                        r.status,
                        r.agree,
                        r.max_abs_diff,
                        r.gauge_offset,
                        r.residual,
                        r.iterations,
                        r.build_time,
                        r.solve_time,
                        r.note,
                    ]
                    for r in result.rows
                ],
            )
        )
    print()
    print(
        "agree: max |difference| after removing each estimate's mean <= 1e-9 + 1e-6 x "
        "spread of the reference; gauge offset: the constant removed."
    )
    return 0


def cmd_scaling(args: argparse.Namespace) -> int:
    from relest_opt.scaling import scaling, write_report
    from relest_opt.solver import available_solvers

    solvers = args.solver or available_solvers()
    sizes = [int(size) for size in args.sizes.split(",")]
    families = args.family.split(",")
    total = len(solvers) * len(sizes) * len(families)
    done = 0

    def progress(run: Any) -> None:
        nonlocal done
        done += 1
        print(
            f"[{done}/{total}] {run.family} n={run.n} {run.solver}: {run.status}",
            file=sys.stderr,
            flush=True,
        )

    runs = [
        run
        for family in families
        for run in scaling(
            solvers,
            family,
            sizes,
            seed=args.seed,
            time_limit=args.time_limit,
            memory_limit_gib=args.memory_gib,
            progress=progress,
        )
    ]
    settings = {
        "families": args.family,
        "sizes": args.sizes,
        "seed": args.seed,
        "time limit s": args.time_limit,
        "memory limit GiB": args.memory_gib,
    }
    command = "relest-opt " + " ".join(sys.argv[1:])
    paths = write_report(runs, Path(args.out), settings, command)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from relest_opt import executors
    from relest_opt.store import ResultStore
    from relest_opt.sweep import load_definition, pending, run_sweep

    definition = load_definition(args.definition)  # every entry checked before any run
    if args.executor == "dask":
        if not args.scheduler:
            raise RelestError("--executor dask needs --scheduler ADDRESS (tcp://host:port)")
        execute = executors.dask(args.scheduler)
    else:
        execute = executors.local(args.jobs)
    store = ResultStore(args.store)
    total = len(definition.tasks())
    todo = len(pending(definition, store))
    print(
        f"sweep {definition.name} ({definition.source}): {total} runs, {total - todo} already "
        f"in {store.path}, {todo} to do",
        file=sys.stderr,
    )
    failures = 0
    with tqdm(total=todo, unit="run", file=sys.stderr, disable=args.quiet) as bar:

        def progress(record: dict[str, Any]) -> None:
            nonlocal failures
            failures += not record["success"]
            bar.set_postfix_str(
                f"{record['label']} {record['family']} n={record['n']}: {record['status']}"
            )
            bar.update()

        try:
            run_sweep(definition, store, execute, progress=progress)
        finally:
            getattr(execute, "close", lambda: None)()
    print(
        f"done: {len(store)} runs in {store.path}; {failures} of {todo} new runs did not "
        "succeed (see relest-opt report)",
        file=sys.stderr,
    )
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from relest_opt.report import write_performance_report
    from relest_opt.store import ResultStore

    store = ResultStore(args.store) if Path(args.store).exists() else None
    if store is None:
        raise RelestError(f"no results store at {args.store}; run relest-opt bench first")
    paths = write_performance_report(store, Path(args.out), sweep=args.sweep)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_speed(args: argparse.Namespace) -> int:
    from relest_opt.speed import measure_speed
    from relest_opt.store import ResultStore

    store = ResultStore(args.store)
    measure_speed(
        store,
        grid_side=args.grid_side,
        expander_n=args.expander_n,
        steps=args.steps,
        log=lambda text: print(text, file=sys.stderr, flush=True),
    )
    return 0


def cmd_estimators(args: argparse.Namespace) -> int:
    from relest_opt.estimators import write_report

    paths = write_report(Path(args.out), log=lambda text: print(text, file=sys.stderr, flush=True))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from relest_opt.reproduce import reproduce

    reproduce(
        Path(args.out), draws=args.draws, log=lambda text: print(text, file=sys.stderr, flush=True)
    )
    return 0


# ---------------------------------------------------------------------- helpers
def _problem(spec: str, args: argparse.Namespace) -> Problem:
    return Problem.simulate(from_spec(spec), seed=args.seed, noise=args.noise)


def _problem_line(p: dict[str, Any]) -> str:
    return (
        f"graph {p['graph']}: n={p['n']}, edges={p['edges']}, seed={p.get('seed')}, "
        f"noise={p.get('noise')}"
    )


def _print_json(payload: dict[str, Any]) -> None:
    print(json.dumps(payload, indent=2, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _parser() -> argparse.ArgumentParser:
    families = "\n".join(f"  {spec_usage(name)}" for name in FAMILIES)
    graph_help = "graph spec, e.g. ring:36, er:36:0.2:seed=3 (see 'relest-opt spectral -h')"
    parser = argparse.ArgumentParser(
        prog="relest-opt",
        description="Estimation from relative measurements: solvers compared in a common gauge.",
    )
    sub = parser.add_subparsers(required=True, metavar="COMMAND")

    p = sub.add_parser("solvers", help="list registered solvers and whether they can run here")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(command=cmd_solvers)

    p = sub.add_parser(
        "spectral",
        help="spectral summary of a graph (Sec. IV)",
        epilog=f"graph families:\n{families}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--graph", required=True, help=graph_help)
    p.add_argument("--method", default="auto", choices=["auto", "dense", "sparse"])
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(command=cmd_spectral)

    for name, func, helptext in (
        ("solve", cmd_solve, "solve one simulated problem with one solver"),
        ("compare", cmd_compare, "every available solver on the same problem(s)"),
    ):
        p = sub.add_parser(name, help=helptext)
        if name == "solve":
            p.add_argument("--graph", required=True, help=graph_help)
            p.add_argument("--solver", required=True, help="solver name (relest-opt solvers)")
            p.add_argument(
                "-o",
                "--option",
                action="append",
                default=[],
                metavar="KEY=VALUE",
                help="solver option, repeatable (e.g. -o eta=0.2 -o max_iter=500)",
            )
            p.add_argument("--states", action="store_true", help="print the estimate")
        else:
            p.add_argument(
                "--graph",
                action="append",
                help=f"{graph_help}; repeatable (default: {', '.join(DEFAULT_GRAPHS)})",
            )
            p.add_argument("--solver", action="append", help="restrict to these solvers")
            p.add_argument(
                "--reference",
                default=None,
                help="reference solver (default: pinv, or sparse-direct if too big)",
            )
            p.add_argument(
                "-o",
                "--option",
                action="append",
                default=[],
                metavar="SOLVER.KEY=VALUE",
                help="solver option, repeatable",
            )
        p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
        p.add_argument(
            "--noise",
            default="uniform",
            help="noise model: uniform[:a], gaussian[:sigma], none (default uniform)",
        )
        p.add_argument("--json", action="store_true", help="print JSON")
        p.set_defaults(command=func)
    p = sub.add_parser("scaling", help="build/solve time against size, isolated runs")
    p.add_argument(
        "--family", default="grid", help="comma-separated: grid, regular, ring (default grid)"
    )
    p.add_argument("--sizes", default="100,1000,10000,100000", help="comma-separated sizes")
    p.add_argument(
        "--solver",
        action="append",
        help="NAME or NAME:key=value,... (repeatable; default: all available)",
    )
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per run")
    p.add_argument("--memory-gib", type=float, default=8.0, help="address-space limit per run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="reports/backends", help="output folder")
    p.set_defaults(command=cmd_scaling)

    p = sub.add_parser("bench", help="run a sweep definition into a results store")
    p.add_argument(
        "definition",
        nargs="?",
        default="quick",
        help="a sweep .toml, or a name in benchmarks/ (quick, full); default quick",
    )
    p.add_argument("--store", default="results.sqlite", help="SQLite results store")
    p.add_argument("--executor", choices=("local", "dask"), default="local")
    p.add_argument("--scheduler", help="Dask scheduler address for --executor dask")
    p.add_argument("--jobs", type=int, default=1, help="local runs at a time (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(command=cmd_bench)

    p = sub.add_parser("speed", help="speed ratios at 10^6 nodes, side by side, into a store")
    p.add_argument("--store", default="results.sqlite", help="SQLite results store")
    p.add_argument("--grid-side", type=int, default=1000, help="grid side (default 1000)")
    p.add_argument("--expander-n", type=int, default=10**6, help="random 4-regular graph size")
    p.add_argument("--steps", type=int, default=10**4, help="distributed steps for the memory run")
    p.set_defaults(command=cmd_speed)

    p = sub.add_parser("report", help="performance report (Markdown, PNG) from a results store")
    p.add_argument("--store", default="results.sqlite", help="SQLite results store")
    p.add_argument("--sweep", help="only this sweep's runs (default: all)")
    p.add_argument("--out", default="reports/performance", help="output folder")
    p.set_defaults(command=cmd_report)

    p = sub.add_parser("estimators", help="distributed estimators: iterations, rates, messages")
    p.add_argument("--out", default="reports/estimators", help="output folder")
    p.set_defaults(command=cmd_estimators)

    p = sub.add_parser("reproduce", help="the paper's Tables I-II and Figures 1-4")
    p.add_argument("--out", default="reports/paper", help="output folder")
    p.add_argument("--draws", type=int, default=200, help="seeds per random family")
    p.set_defaults(command=cmd_reproduce)
    return parser


if __name__ == "__main__":
    sys.exit(main())
