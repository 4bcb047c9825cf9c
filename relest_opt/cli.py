"""The ``relest-opt`` command line: solvers, spectral, solve, compare, scaling, bench, speed,
report, estimators, reproduce.

Every command prints a plain aligned table, or JSON with ``--json``. Bad input ends with a
one-line ``error: ...`` and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from relest_opt import __version__
from relest_opt.bench.compare import AGREEMENT_RTOL, compare
from relest_opt.core.environment import describe_machine, machine_info
from relest_opt.core.errors import InvalidProblem, RelestError
from relest_opt.core.options import options_for, parse_assignments
from relest_opt.core.problem import Problem
from relest_opt.core.record import Record, json_default
from relest_opt.core.registry import get_solver, is_available, registered_names, registry
from relest_opt.core.solve import solve
from relest_opt.core.solver import ACCURACY_TIERS
from relest_opt.core.spectral import spectral_summary
from relest_opt.core.tables import format_table
from relest_opt.graphs import FAMILIES, from_spec, spec_usage
from relest_opt.parallel.mpi import SCHEMES as MPI_SCHEMES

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
    except BrokenPipeError:  # the reader went away (relest-opt ... | head): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # a folder or file the command cannot write
        print(f"error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 2
    except Exception as exc:  # a bug: still one line, and a non-zero exit
        print(
            f"error: internal error ({type(exc).__name__}: {exc}); please report it with the "
            "command that caused it",
            file=sys.stderr,
        )
        return 3


# ---------------------------------------------------------------------- commands
def cmd_solvers(args: argparse.Namespace) -> int:
    if args.options:
        return _print_schema(args.options, args.json)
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


def cmd_check(args: argparse.Namespace) -> int:
    """The conformance battery on each named solver; exit 1 when any check failed."""
    from relest_opt.bench.runner import resolve_solver
    from relest_opt.kit import check_solver

    try:  # every name resolved before the first check runs
        solvers = [get_solver(n) if ":" not in n else resolve_solver(n) for n in args.names]
    except (ImportError, AttributeError) as exc:
        raise RelestError(f"cannot import the solver to check: {exc}") from None
    options = _options_by_solver(args.option, args.names)
    reports = []
    for name, solver in zip(args.names, solvers, strict=True):
        given = options[name] or None  # none given: the solver's conformance options
        if not args.json:
            print(f"checking {name} ...", file=sys.stderr, flush=True)
        reports.append(check_solver(solver, given, raise_on_failure=False))
    failed = [r for r in reports if not r.passed]
    if args.json:
        _print_json(
            {
                "passed": not failed,
                "reports": [
                    {
                        "solver": r.solver,
                        "passed": r.passed,
                        "results": [asdict(c) for c in r.results],
                    }
                    for r in reports
                ],
            }
        )
    else:
        for report in reports:
            print(report)
            names = ", ".join(r.name for r in report.failures)
            verdict = f"FAILED: {names}" if not report.passed else "all checks passed"
            print(f"{report.solver}: {verdict}\n")
    return 1 if failed else 0


def _print_schema(name: str, as_json: bool) -> int:
    solver = get_solver(name)
    rows = solver.option_schema().rows()
    if as_json:
        keys = ("name", "default", "accepts", "help")
        _print_json(
            {"solver": name, "options": [dict(zip(keys, row, strict=True)) for row in rows]}
        )
        return 0
    print(f"{name}: {solver.summary}")
    print(format_table(["option", "default", "accepts", "meaning"], rows))
    if solver.tight_options:
        print(f"\ntight settings (reach the core's 1e-8): {dict(solver.tight_options)}")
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
    _check_output(args)
    problem = _read_or_simulate(args)
    options = _options_by_solver(args.option, [args.solver])[args.solver]
    tier = get_solver(args.solver).tier_options(args.accuracy)
    sol = solve(problem, args.solver, **{**tier, **options})
    record = Record.from_solution(sol).describe(problem)
    code = 0 if sol.converged else 1  # the job is a converged estimate; say it failed
    if args.output:
        _write_estimate(Path(args.output), problem, sol.x)
    if args.json:
        _print_json(
            {**record.as_dict(), "x": problem.states_by_label(sol.x) if args.states else None}
        )
        return code
    print(_problem_line(record))
    print(format_table(["field", "value"], [[k, getattr(record, k)] for k in SOLVE_FIELDS]))
    if args.states:
        print()
        print(format_table(["node", "x"], list(problem.states_by_label(sol.x).items())))
    return code


SOLVE_FIELDS = (
    "solver",
    "status",
    "converged",
    "residual",
    "iterations",
    "build_time",
    "solve_time",
    "backend",
    "backend_version",
    "backend_status",
    "gauge",
    "message",
)


def cmd_compare(args: argparse.Namespace) -> int:
    solvers = args.solver or registered_names()
    options = _options_by_solver(args.option, solvers)
    if args.measurements:
        problems = [_read(args.measurements, args)]
    elif args.dataset:
        problems = [_dataset(args)]
    else:
        problems = [_problem(spec, args) for spec in args.graph or DEFAULT_GRAPHS]
    from relest_opt.core.registry import least_squares_solvers

    total = len(args.solver or least_squares_solvers()) * len(problems)
    done = 0

    def progress(row: Record) -> None:
        nonlocal done
        done += 1
        seconds = (row.build_time or 0.0) + (row.solve_time or 0.0)
        print(
            f"[{done}/{total}] {row.solver}: {row.status} ({seconds:.2g} s)",
            file=sys.stderr,
            flush=True,
        )

    results = []
    for problem in problems:
        print(f"{_problem_line(Record(solver='').describe(problem))} ...", file=sys.stderr)
        results.append(
            compare(
                problem,
                args.solver,
                reference=args.reference,
                options=options,
                accuracy=args.accuracy,
                progress=progress,
            )
        )
    machine = machine_info()
    if args.json:
        _print_json({"machine": machine, "comparisons": [r.as_dict() for r in results]})
        return 0
    print(f"machine: {describe_machine(machine)}")
    columns = ["solver", "status", "agree", "max_abs_diff", "gauge_offset", "residual"]
    columns += ["iterations", "build_time", "solve_time", "note"]
    headers = ["solver", "status", "agree", "max|diff|", "gauge offset", "residual", "iters"]
    headers += ["build s", "solve s", "note"]
    for result in results:
        print()
        print(
            f"{_problem_line(result.problem)}; reference: {result.reference}; "
            f"accuracy: {result.accuracy}"
        )
        rows = [[getattr(r, c) for c in columns] for r in result.rows]
        print(format_table(headers, rows))
    print()
    rtol = AGREEMENT_RTOL[args.accuracy]
    print(
        f"agree: max |difference| after removing each estimate's mean <= 1e-9 + {rtol:g} x "
        "spread of the reference; gauge offset: the constant removed."
    )
    return 0


def cmd_scaling(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import parse_definition, read_definition
    from relest_opt.reports import backends

    data, source = read_definition("backends")
    known = [g["family"] for g in data["graphs"]]
    families = args.family.split(",") if args.family else known
    unknown = sorted(set(families) - set(known))
    if unknown:
        raise InvalidProblem(
            f"unknown family {', '.join(unknown)}; the backends sweep has {', '.join(known)}"
        )
    sizes = [_size(size) for size in args.sizes.split(",")] if args.sizes else None
    data["graphs"] = [
        {**g, "sizes": sizes or g["sizes"]} for g in data["graphs"] if g["family"] in families
    ]
    if args.solver:
        data["solvers"] = [{"name": name} for name in args.solver]
    names = [entry["name"] for entry in data["solvers"]]
    options = _options_by_solver(args.option, list(dict.fromkeys(names)))
    for entry in data["solvers"]:
        entry["options"] = {**entry.get("options", {}), **options[entry["name"]]}
    data.update(seeds=[args.seed], time_limit=args.time_limit, memory_limit_gib=args.memory_gib)
    definition = parse_definition(data, source=source)  # every entry checked before any run
    records = _sweep_records(definition, args.store)
    settings = {
        "families": ",".join(families),
        "sizes": args.sizes or "as in backends.toml",
        "seed": args.seed,
        "time limit s": args.time_limit,
        "memory limit GiB": args.memory_gib,
    }
    command = "relest-opt " + " ".join(sys.argv[1:])
    paths = backends.write(Path(args.out), records, settings, command)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_frameworks(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import load_definition
    from relest_opt.reports import frameworks

    definition = load_definition("frameworks")  # every entry checked before any run
    records = _sweep_records(definition, args.store)
    command = "relest-opt " + " ".join(sys.argv[1:])
    paths = frameworks.write(Path(args.out), records, command)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _sweep_records(definition: Any, store_path: str) -> list[Record]:
    """Run ``definition`` into the store (resuming), with a line per run on stderr, and
    return the records of exactly its runs."""
    from relest_opt.bench import executors
    from relest_opt.bench.store import ResultStore
    from relest_opt.bench.sweep import run_sweep

    store = ResultStore(store_path)
    tasks = definition.tasks()
    print(f"{definition.name}: {len(tasks)} runs into {store.path}", file=sys.stderr)
    done = 0

    def progress(record: Record) -> None:
        nonlocal done
        done += 1
        print(
            f"[{done}/{len(tasks)}] {record.family} n={record.n} {record.label}: {record.status}",
            file=sys.stderr,
            flush=True,
        )

    run_sweep(definition, store, executors.local(1), progress=progress)
    keys = {task.key for task in tasks}
    return [r for r in store.records(definition.name) if r.key in keys]


def _at_least_one(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {value}")
    return value


def _size(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise InvalidProblem(f"--sizes takes integers, got {text!r}") from None


def cmd_bench(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from relest_opt.bench import executors
    from relest_opt.bench.store import ResultStore
    from relest_opt.bench.sweep import load_definition, pending, run_sweep

    definition = load_definition(args.definition)  # every entry checked before any run
    if args.dry_run:
        tasks = definition.tasks()
        print(
            f"sweep {definition.name} ({definition.source}): {len(tasks)} runs of "
            f"{len(definition.solvers)} solver entries on {len(definition.graphs)} graph "
            f"families, sizes {sorted({t.size for t in tasks})}; checked, nothing run"
        )
        return 0
    if args.executor == "dask":
        if not args.scheduler:
            raise RelestError("--executor dask needs --scheduler ADDRESS (tcp://host:port)")
        execute = executors.dask(args.scheduler)
    else:
        execute = executors.local(args.jobs)
    store = ResultStore(args.store)
    total = len(definition.tasks())
    waiting = pending(definition, store, retry=args.retry)
    todo = len(waiting)
    print(
        f"sweep {definition.name} ({definition.source}): {total} runs, {total - todo} already "
        f"in {store.path}, {todo} to do",
        file=sys.stderr,
    )
    failures, finished = 0, 0
    # the bar counts work, not runs: runs go smallest first, and a run costs about a process
    # start plus time in proportion to its size, so an ETA from run counts comes out low
    work = {task.key: _run_work(task.size) for task in waiting}
    bar_options = {"unit": "work", "file": sys.stderr, "disable": args.quiet}
    with tqdm(total=round(sum(work.values()), 1), **bar_options) as bar:

        def progress(record: Record) -> None:
            nonlocal failures, finished
            failures += not record.success
            finished += 1
            bar.set_postfix_str(
                f"{finished}/{todo} runs; {record.label} {record.family} n={record.n}: "
                f"{record.status}"
            )
            bar.update(round(work.get(record.key, 1.0), 1))

        left: list = []
        try:
            run_sweep(definition, store, execute, progress=progress, retry=args.retry, left=left)
        finally:
            getattr(execute, "close", lambda: None)()
    print(
        f"done: {len(store)} runs in {store.path}; {failures} of {todo} new runs did not "
        "succeed (see relest-opt report)",
        file=sys.stderr,
    )
    if left:
        print(
            f"{len(left)} runs were held by another bench on this store and left to it; run "
            "this command again once it is done to pick up any it did not finish",
            file=sys.stderr,
        )
    if args.compare:
        return _gate(definition.name, store, args)
    return 0


def _run_work(size: int) -> float:
    """A run's expected cost in units of one process start: the start, plus its size (a run
    on 2 x 10^4 nodes costs about one more start on the machines measured)."""
    return 1.0 + size / 2e4


def _gate(sweep: str, store: Any, args: argparse.Namespace) -> int:
    """``bench --compare BASELINE``: this sweep's runs against the baseline's (bench/gate.py)."""
    from relest_opt.bench import gate
    from relest_opt.bench.store import ResultStore

    if not Path(args.compare).is_file():
        raise InvalidProblem(f"--compare {args.compare}: no such results store")
    baseline = ResultStore(args.compare).records(sweep)
    if not baseline:
        raise InvalidProblem(f"--compare {args.compare} holds no runs of sweep {sweep!r}")
    result = gate.compare(
        store.records(sweep), baseline, slower=args.slower, absolute=args.absolute
    )
    paired = sum(p.verdict != "new" for p in result.pairings)
    print(
        f"gate: {paired} runs paired with {args.compare} (times normalised by the median "
        f"ratio {result.scale:.3g}{', not' if args.absolute else ''}); "
        f"{len(result.regressions)} regression(s) beyond {args.slower:g}x or in accuracy"
    )
    if result.regressions:
        rows = [
            [p.label, p.graph, p.verdict, p.baseline_status, p.status, p.baseline_time, p.time,
             p.ratio]
            for p in result.regressions
        ]  # fmt: skip
        headers = ["solver", "graph", "verdict", "was", "now", "was s", "now s", "ratio"]
        print(format_table(headers, rows))
    return 0 if result.passed else 1


def cmd_report(args: argparse.Namespace) -> int:
    from relest_opt.bench.store import ResultStore
    from relest_opt.reports import performance

    store = ResultStore(args.store) if Path(args.store).exists() else None
    if store is None:
        raise RelestError(f"no results store at {args.store}; run relest-opt bench first")
    paths = performance.write(Path(args.out), store, sweep=args.sweep)
    if args.html:
        from relest_opt.reports.html import write_html

        paths.append(write_html(store.records(args.sweep), Path(args.out) / "report.html"))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_speed(args: argparse.Namespace) -> int:
    from relest_opt.bench.speed import check_subset, measure_speed
    from relest_opt.bench.store import ResultStore

    if args.threads < 1 or args.repeats < 1:
        raise RelestError(
            f"--threads and --repeats must be >= 1, got {args.threads} and {args.repeats}"
        )
    methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
    sections = [m.strip() for m in args.sections.split(",")] if args.sections else None
    check_subset(methods, sections)  # refused before any measurement
    command = ["speed", "--store", args.store, "--grid-side", str(args.grid_side)]
    command += ["--expander-n", str(args.expander_n), "--steps", str(args.steps)]
    command += ["--repeats", str(args.repeats)]
    command += ["--methods", args.methods] if args.methods else []
    command += ["--sections", args.sections] if args.sections else []
    from relest_opt.graphs.specs import parse_spec

    for spec in args.graph or []:
        parse_spec(spec)  # a bad spec is refused before any measurement
        command += ["--graph", spec]
    pinned = _pinned(args.threads, [*command, "--threads", str(args.threads)])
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
        log=lambda text: print(text, file=sys.stderr, flush=True),
    )
    for result in results:
        print(f"\n{result['title']} ({result['machine']})")
        print(format_table(result["columns"], result["rows"]))
    print(f"\nstored in {store.path}; relest-opt report --store {store.path} writes the report")
    return 0


def cmd_quality(args: argparse.Namespace) -> int:
    from relest_opt.reports import quality

    return _wrote(quality.write(Path(args.out), log=_log))


def cmd_uncertainty(args: argparse.Namespace) -> int:
    import numpy as np

    from relest_opt.quality.uncertainty import uncertainty

    _check_output(args)
    problem = _read_or_simulate(args)
    result = uncertainty(problem, args.method, probes=args.probes, seed=args.seed)
    if args.output:
        columns = [problem.nodes, (repr(float(v)) for v in result.variance)]
        header = ["node", "variance"]
        if result.error is not None:
            columns.append(repr(float(v)) for v in result.error)
            header.append("standard_error")
        _write_rows(Path(args.output), header, zip(*columns, strict=True))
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
        _print_json(summary)
    else:
        print(format_table(["quantity", "value"], list(summary.items())))
    return 0


def cmd_robust(args: argparse.Namespace) -> int:
    from relest_opt.reports import robust

    pinned = _pinned(1, ["robust", "--out", args.out])
    if pinned is not None:
        return pinned
    return _wrote(robust.write(Path(args.out), log=_log))


def _pinned(threads: int, command: list[str]) -> int | None:
    """Run ``relest-opt COMMAND`` again in a fresh process with BLAS/OpenMP pinned to
    ``threads`` (they read their thread counts when they load, which has happened here) and
    return its exit code; None when this process is pinned so already."""
    import subprocess

    from relest_opt.bench.runner import thread_limits
    from relest_opt.core.environment import THREAD_VARIABLES

    if all(os.environ.get(name) == str(threads) for name in THREAD_VARIABLES):
        return None
    env = {**os.environ, **thread_limits(threads)}
    return subprocess.run([sys.executable, "-m", "relest_opt", *command], env=env).returncode


def cmd_mpi(args: argparse.Namespace) -> int:
    """``mpiexec -n P relest-opt mpi ...``: the scheme over MPI ranks (parallel/mpi.py)."""
    try:
        from mpi4py import MPI
    except ImportError:
        raise RelestError(
            "relest-opt mpi needs mpi4py and an MPI: pip install -e '.[mpi]', then "
            "mpiexec -n 2 relest-opt mpi ..."
        ) from None
    from relest_opt.core.environment import THREAD_VARIABLES
    from relest_opt.parallel import mpi

    comm = MPI.COMM_WORLD
    _check_output(args)
    if comm.Get_rank() == 0 and any(os.environ.get(v) != "1" for v in THREAD_VARIABLES[:2]):
        print(
            "warning: BLAS/OpenMP threads are not pinned; run with OMP_NUM_THREADS=1 "
            "OPENBLAS_NUM_THREADS=1 mpiexec ... (unpinned, 2 ranks on 2 cores measured 8x "
            "slower per iteration)",
            file=sys.stderr,
        )
    problem = _rank_part(comm, args)
    options = _options_by_solver(args.option, [args.solver])[args.solver]
    solution, costs = mpi.run(comm, problem, args.solver, options, exchange=args.exchange)
    if solution is None:  # the other ranks: rank 0 reports
        return 0
    record = Record.from_solution(solution).describe(problem)
    record.graph = args.graph or args.measurements or args.dataset
    if args.output:
        _write_estimate(Path(args.output), problem, solution.x)
    code = 0 if solution.converged else 1
    if args.json:
        _print_json({**record.as_dict(), "mpi": costs})
        return code
    print(_problem_line(record))
    rows = [[k, getattr(record, k)] for k in SOLVE_FIELDS] + [[k, v] for k, v in costs.items()]
    print(format_table(["field", "value"], rows))
    return code


def _rank_part(comm: Any, args: argparse.Namespace) -> Any:
    """This rank's part of the problem of ``relest-opt mpi``: of ``--graph`` simulated pair
    block by pair block (never the whole problem's values), or of the file (or data set),
    which every rank reads whole and then drops but for its own pairs."""
    from relest_opt.graphs import index_from_spec
    from relest_opt.parallel import mpi

    if args.graph:
        index = index_from_spec(args.graph)
        return mpi.simulated_part(
            comm, index, args.seed, args.noise, args.partition,
            anchors=lambda truth: _anchor_values(args, index.nodes, truth),
        )  # fmt: skip
    whole = _read(args.measurements, args) if args.measurements else _dataset(args)
    return mpi.part_of(comm, whole, args.partition)


def _wrote(paths: Sequence[Path]) -> int:
    """Say what a report command wrote."""
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_mpi_report(args: argparse.Namespace) -> int:
    from relest_opt.reports import mpi as mpi_report

    return _wrote(mpi_report.write(Path(args.out), log=_log))


def cmd_diagnose(args: argparse.Namespace) -> int:
    from relest_opt.quality.diagnostics import diagnose

    _check_output(args)
    if args.top < 0:
        raise InvalidProblem(f"--top must be >= 0, got {args.top}")
    problem = _read_or_simulate(args)
    if problem.dim > 1:
        raise InvalidProblem("diagnose needs scalar states; pick one with --coordinate")
    options = _options_by_solver(args.option, [args.solver])[args.solver]
    found = diagnose(problem, solver=args.solver, threshold=args.threshold, **options)
    if args.output:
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
        _write_rows(Path(args.output), header, rows)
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
        _print_json({**summary, "top": top})
        return code
    print(format_table(["quantity", "value"], list(summary.items())))
    if top:
        print()
        print(format_table(list(top[0]), [list(row.values()) for row in top]))
    if code:
        print(f"\nthe estimate did not converge: {found.info.get('message')}", file=sys.stderr)
    return code


def cmd_estimators(args: argparse.Namespace) -> int:
    from relest_opt.reports import estimators

    return _wrote(estimators.write(Path(args.out), log=_log))


def cmd_reproduce(args: argparse.Namespace) -> int:
    from relest_opt.reports import paper

    paths = paper.write(Path(args.out), draws=args.draws, log=_log)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------- helpers
def _problem(spec: str, args: argparse.Namespace) -> Problem:
    problem = Problem.simulate(
        from_spec(spec),
        seed=args.seed,
        noise=args.noise,
        outliers=args.outliers,
        outlier_scale=args.outlier_scale,
    )
    return _anchored(problem, args)


def _read(path: str, args: argparse.Namespace) -> Problem:
    problem = Problem.read(path, format=args.format, coordinate=args.coordinate)
    return _anchored(problem, args)


def _anchored(problem: Problem, args: argparse.Namespace) -> Problem:
    """``problem`` with the known nodes of ``--anchor`` (:func:`_anchor_values`)."""
    known = _anchor_values(args, problem.nodes, problem.true_states)
    return problem if known is None else problem.with_anchors(known)


def _anchor_values(
    args: argparse.Namespace, nodes: Sequence[Any], truth: Any
) -> dict[Any, float] | None:
    """``--anchor LABEL=VALUE`` (repeatable): known nodes; a label is matched against the
    nodes' labels as text; ``--anchor LABEL`` alone takes a simulated problem's true state
    (``truth``, in node order). None without ``--anchor``."""
    entries = getattr(args, "anchor", None)
    if not entries:
        return None
    by_text = {str(node): k for k, node in enumerate(nodes)}
    known = {}
    for entry in entries:
        text, _, value = entry.partition("=")
        if text not in by_text:
            raise InvalidProblem(f"--anchor {entry}: {text!r} is not a node of the problem")
        k = by_text[text]
        if not value:
            if truth is None:
                raise InvalidProblem(f"--anchor {entry}: give LABEL=VALUE (no true states)")
            known[nodes[k]] = float(truth[k])
            continue
        try:
            known[nodes[k]] = float(value)
        except ValueError:
            raise InvalidProblem(f"--anchor {entry}: {value!r} is not a number") from None
    return known


def _check_output(args: argparse.Namespace) -> None:
    """Refuse an ``--output`` that is a folder before any work."""
    if args.output and Path(args.output).is_dir():
        raise InvalidProblem(f"--output {args.output} is a directory; give a file path")
    if args.output and any(p.exists() and not p.is_dir() for p in Path(args.output).parents):
        raise InvalidProblem(f"--output {args.output}: a folder on its path is a file")


def _read_or_simulate(args: argparse.Namespace) -> Problem:
    if args.measurements:
        return _read(args.measurements, args)
    if args.dataset:
        return _dataset(args)
    return _problem(args.graph, args)


def _dataset(args: argparse.Namespace) -> Problem:
    from relest_opt import datasets

    problem = datasets.load(args.dataset, coordinate=args.coordinate, seed=args.seed)
    return _anchored(problem, args)


def cmd_datasets(args: argparse.Namespace) -> int:
    from relest_opt import datasets

    reasons = datasets.available()
    rows = [
        [d.name, reasons[d.name] is None, d.description, f"{d.file} ({d.licence})"]
        for d in map(datasets.info, datasets.names())
    ]
    if args.json:
        keys = ("name", "available", "description", "source")
        _print_json({"datasets": [dict(zip(keys, row, strict=True)) for row in rows]})
        return 0
    print(format_table(["data set", "available", "what", "source (licence)"], rows))
    return 0


def _write_estimate(path: Path, problem: Problem, x: Any) -> None:
    """``node,estimate`` rows, in the problem's node order; written whole or not at all."""
    import numpy as np

    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        rows = zip(problem.nodes, (repr(float(v)) for v in x), strict=True)
        _write_rows(path, ["node", "estimate"], rows)
        return
    header = ["node", *(f"estimate_{'xyz'[k]}" for k in range(x.shape[1]))]
    rows = ([node, *map(repr, map(float, row))] for node, row in zip(problem.nodes, x, strict=True))
    _write_rows(path, header, rows)


def _write_rows(path: Path, header: Sequence[str], rows: Any) -> None:
    """A CSV file written whole or not at all (a partial file, then renamed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    with partial.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
    partial.replace(path)


def _problem_line(p: Record) -> str:
    return f"graph {p.graph}: n={p.n}, edges={p.edges}, seed={p.seed}, noise={p.noise}"


def _options_by_solver(entries: Sequence[str], solvers: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``-o [SOLVER.]KEY=VALUE`` entries as options per solver: a prefixed key goes to its
    solver, an unprefixed one to every solver of the command that accepts it (refused when
    none does); a prefix naming a solver the command does not run is refused."""
    if not entries:
        return {name: {} for name in solvers}
    assignments = parse_assignments(entries)
    strangers = sorted(
        str(name) for name in assignments if name is not None and name not in solvers
    )
    if strangers:
        raise InvalidProblem(
            f"-o names solver(s) {', '.join(strangers)}, which this command does not run "
            f"(it runs {', '.join(solvers)})"
        )
    if len(solvers) == 1:  # every unprefixed key is the one solver's; the core checks them
        return {solvers[0]: {**assignments.get(None, {}), **assignments.get(solvers[0], {})}}
    accepted = {name: get_solver(name).schema for name in solvers if is_available(name)}
    orphans = sorted(
        key
        for key in assignments.get(None, {})
        if not any(key in schema for schema in accepted.values())
    )
    if orphans:
        raise InvalidProblem(f"no solver of this command accepts option(s) {', '.join(orphans)}")
    return {name: options_for(assignments, name, list(accepted.get(name, {}))) for name in solvers}


def _print_json(payload: dict[str, Any]) -> None:
    print(json.dumps(payload, indent=2, default=json_default))


OPTION_HELP = (
    "solver option [SOLVER.]KEY=VALUE, repeatable; without SOLVER. it goes to every solver "
    "of the command that accepts it (e.g. -o max_iter=500 -o osqp.eps_abs=1e-9); "
    "'relest-opt solvers --options NAME' lists a solver's options"
)


def _file_sources(p: argparse.ArgumentParser, source: Any) -> None:
    """``--measurements FILE`` and ``--dataset NAME`` (in the ``source`` group beside
    ``--graph``), and how to read a file."""
    source.add_argument(
        "--measurements",
        metavar="FILE",
        help="your measurements: CSV with header i,j,value[,weight], or a 2-D pose graph "
        "(.g2o: VERTEX_SE2/EDGE_SE2, .graph: TORO VERTEX2/EDGE2)",
    )
    source.add_argument(
        "--dataset", metavar="NAME", help="a shipped data set (relest-opt datasets)"
    )
    p.add_argument(
        "--format", choices=("csv", "g2o", "toro"), help="file format (default: guessed)"
    )
    p.add_argument(
        "--coordinate",
        choices=("x", "y"),
        default="x",
        help="pose graphs: the translation coordinate to estimate (default x)",
    )


def _anchor_argument(parser: argparse.ArgumentParser, which: str = "") -> None:
    """``--anchor LABEL[=VALUE]``, read by :func:`_anchored`."""
    parser.add_argument(
        "--anchor",
        action="append",
        metavar="LABEL[=VALUE]",
        help=f"a known node, repeatable{which}; without =VALUE a simulated node's true state",
    )


def _option_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "-o",
        "--option",
        action="append",
        default=[],
        metavar="[SOLVER.]KEY=VALUE",
        help=OPTION_HELP,
    )


# Where commands write unless told: never the committed reports/ (regenerating those takes an
# explicit --out reports/NAME), and ignored by git, so trying a command leaves a clone clean.
OUTPUT = "relest-output"
STORE = f"{OUTPUT}/results.sqlite"


def _parser() -> argparse.ArgumentParser:
    families = "\n".join(f"  {spec_usage(name)}" for name in FAMILIES)
    graph_help = "graph spec, e.g. ring:36, er:36:0.2:seed=3 (families: relest-opt spectral -h)"
    parser = argparse.ArgumentParser(
        prog="relest-opt",
        description="Estimation from relative measurements: solvers compared in a common gauge.",
    )
    parser.add_argument("--version", action="version", version=f"relest-opt {__version__}")
    sub = parser.add_subparsers(required=True, metavar="COMMAND")

    p = sub.add_parser("solvers", help="list registered solvers and whether they can run here")
    p.add_argument("--options", metavar="NAME", help="list one solver's options instead")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(command=cmd_solvers)

    p = sub.add_parser(
        "check",
        help="run the conformance kit on solvers; exit 1 if a check fails",
        description="The battery every built-in solver passes (agreement with the optimum on "
        "regular, non-regular, weighted, one-way and labelled problems, option checks, "
        "determinism, ...), at the solver's conformance options unless -o gives others.",
    )
    p.add_argument(
        "names",
        nargs="+",
        metavar="SOLVER",
        help="registered names, or package.module:Class for a class not yet registered",
    )
    _option_argument(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(command=cmd_check)

    p = sub.add_parser("datasets", help="the data sets shipped with installed packages")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(command=cmd_datasets)

    p = sub.add_parser(
        "spectral",
        help="spectral summary of a graph (Sec. IV)",
        epilog=f"graph families:\n{families}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--graph", required=True, help="graph spec, e.g. ring:36 (families below)")
    p.add_argument(
        "--method",
        default="auto",
        choices=["auto", "dense", "sparse"],
        help="eigensolver: dense eigvalsh, sparse Lanczos, or auto (dense up to 1000 nodes)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(command=cmd_spectral)

    for name, func, helptext in (
        ("solve", cmd_solve, "solve one simulated problem with one solver"),
        ("compare", cmd_compare, "every available solver on the same problem(s)"),
        ("uncertainty", cmd_uncertainty, "each node's error variance (and its standard error)"),
        ("diagnose", cmd_diagnose, "suspected bad measurements and the Hodge decomposition"),
    ):
        p = sub.add_parser(name, help=helptext)
        source = p.add_mutually_exclusive_group(required=name != "compare")
        _anchor_argument(p)
        if name == "uncertainty":
            source.add_argument("--graph", help=f"{graph_help}; simulated measurements")
            p.add_argument(
                "--method",
                choices=("exact", "estimate"),
                default="exact",
                help="exact: selected inversion; estimate: randomized, with standard errors",
            )
            p.add_argument("--probes", type=int, default=200, help="estimate: random probes")
            p.add_argument("--output", metavar="FILE", help="write node,variance[,error] (CSV)")
        elif name == "diagnose":
            source.add_argument("--graph", help=f"{graph_help}; simulated measurements")
            p.add_argument("--solver", default="gnc", help="the estimate to diagnose (default gnc)")
            p.add_argument(
                "--threshold",
                type=float,
                default=3.0,
                help="suspect: |residual| above this many noise scales (default 3)",
            )
            p.add_argument("--top", type=int, default=10, help="suspects to print (default 10)")
            p.add_argument(
                "--output", metavar="FILE", help="write every measurement's residual (CSV)"
            )
        elif name == "solve":
            source.add_argument("--graph", help=f"{graph_help}; simulated measurements")
            p.add_argument("--solver", required=True, help="solver name (relest-opt solvers)")
            p.add_argument("--states", action="store_true", help="print the estimate")
            p.add_argument("--output", metavar="FILE", help="write node,estimate rows (CSV)")
        else:
            source.add_argument(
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
        _file_sources(p, source)
        _option_argument(p)
        if name in ("solve", "compare"):
            p.add_argument(
                "--accuracy",
                choices=ACCURACY_TIERS,
                default="default",
                help="accuracy tier: the backends' defaults, high (tight settings, "
                "tol 1e-8) or low (tol 1e-4) (default: %(default)s)",
            )
        p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
        p.add_argument(
            "--noise",
            default="uniform",
            help="noise model: uniform[:a], gaussian[:sigma], none (default uniform)",
        )
        p.add_argument(
            "--outliers",
            type=float,
            default=0.0,
            help="simulation: fraction of measurements that are gross errors (default 0)",
        )
        p.add_argument(
            "--outlier-scale",
            type=float,
            default=10.0,
            help="simulation: gross errors are U(-S, S) (default 10)",
        )
        p.add_argument("--json", action="store_true", help="print JSON")
        p.set_defaults(command=func)

    p = sub.add_parser(
        "mpi",
        help="a distributed scheme as MPI processes: mpiexec -n P relest-opt mpi ...",
        description="Run under mpiexec; every rank draws the measurements of --graph and --seed "
        "that touch its block of nodes (the values of Problem.simulate(index_from_spec(SPEC), "
        "seed=S)), or reads the file and keeps those, builds only its rows and exchanges halo "
        "states with its neighbouring ranks; the core's check runs over the ranks; rank 0 "
        "reports.",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--graph", help=graph_help)
    _file_sources(p, source)
    p.add_argument("--solver", required=True, help=f"one of {', '.join(MPI_SCHEMES)}")
    p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    p.add_argument("--noise", default="uniform", help="noise model (default uniform)")
    p.add_argument("--output", metavar="FILE", help="write node,estimate rows (CSV)")
    _anchor_argument(p, " (sigma0 and sigma-eta only)")
    p.add_argument(
        "--partition",
        choices=("contiguous", "metis"),
        default="contiguous",
        help="blocks of node indices, or METIS through pymetis (default %(default)s)",
    )
    p.add_argument(
        "--exchange",
        choices=("point-to-point", "neighbourhood"),
        default="point-to-point",
        help="halo exchange: Isend/Irecv per neighbouring rank, or one Neighbor_alltoallv "
        "(default %(default)s)",
    )
    _option_argument(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(command=cmd_mpi)

    p = sub.add_parser(
        "scaling",
        help="build/solve time against size: the backends sweep, then its report",
    )
    p.add_argument("--family", help="comma-separated subset of grid, regular (default both)")
    p.add_argument("--sizes", help="comma-separated sizes (default: backends.toml's)")
    p.add_argument("--solver", action="append", help="restrict to these solvers (repeatable)")
    _option_argument(p)
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per run (default 60)")
    p.add_argument(
        "--memory-gib", type=float, default=8.0, help="address-space limit per run (default 8)"
    )
    p.add_argument("--seed", type=int, default=0, help="problem seed (default 0)")
    p.add_argument("--store", default=f"{OUTPUT}/scaling.sqlite", help="results store")
    p.add_argument("--out", default=f"{OUTPUT}/backends", help="output folder")
    p.set_defaults(command=cmd_scaling)

    p = sub.add_parser(
        "frameworks", help="GTSAM, Ceres and g2o beside relest-opt: the sweep, then its report"
    )
    p.add_argument("--store", default=f"{OUTPUT}/frameworks.sqlite", help="results store")
    p.add_argument("--out", default=f"{OUTPUT}/frameworks", help="output folder")
    p.set_defaults(command=cmd_frameworks)

    p = sub.add_parser("bench", help="run a sweep definition into a results store")
    p.add_argument(
        "definition",
        nargs="?",
        default="quick",
        help="a sweep .toml, or a shipped name (quick, full, backends); default quick",
    )
    p.add_argument("--store", default=STORE, help="SQLite results store")
    p.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="where runs execute: forked from warm local workers, or on a Dask cluster",
    )
    p.add_argument("--scheduler", help="Dask scheduler address for --executor dask")
    p.add_argument("--jobs", type=int, default=1, help="local runs at a time (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--compare",
        metavar="BASELINE",
        help="regression gate: then compare with this store's runs of the sweep; exit 1 if "
        "a run got slower (relative to the sweep) or less accurate",
    )
    p.add_argument(
        "--slower",
        type=float,
        default=1.5,
        help="--compare: the slowdown a run may show (default %(default)s)",
    )
    p.add_argument(
        "--absolute",
        action="store_true",
        help="--compare: raw time ratios, not normalised by the sweep's median",
    )
    p.add_argument(
        "--dry-run", action="store_true", help="check the definition, print the plan, run nothing"
    )
    p.add_argument(
        "--retry",
        action="store_true",
        help="run again what timed out, crashed or failed (finished answers are kept)",
    )
    p.set_defaults(command=cmd_bench)
    p = sub.add_parser("speed", help="speed ratios at 10^6 nodes, side by side, into a store")
    p.add_argument("--store", default=STORE, help="SQLite results store")
    p.add_argument("--grid-side", type=int, default=1000, help="grid side (default 1000)")
    p.add_argument("--expander-n", type=int, default=10**6, help="random 4-regular graph size")
    p.add_argument("--steps", type=int, default=10**4, help="distributed steps for the memory run")
    p.add_argument(
        "--repeats", type=int, default=3, help="interleaved repetitions; medians are reported"
    )
    p.add_argument(
        "--threads", type=int, default=1, help="BLAS/OpenMP threads the timings are pinned to"
    )
    p.add_argument(
        "--graph",
        action="append",
        metavar="SPEC",
        help="measure these graphs instead of the grid and the expander (repeatable)",
    )
    p.add_argument(
        "--methods",
        metavar="NAMES",
        help="comma-separated solvers and direct calls to time (default all: auto, apxchol-pcg, "
        "approx-chol-cg, amg-cg, cg, pyamg, approx-chol, apxchol, jacobi-cg, superlu)",
    )
    p.add_argument(
        "--sections",
        metavar="NAMES",
        help="comma-separated measurements to make (default all: exact, user, build, steps, "
        "setup, memory; user and build need exact)",
    )
    p.set_defaults(command=cmd_speed)

    p = sub.add_parser("report", help="performance report (Markdown, PNG) from a results store")
    p.add_argument("--store", default=STORE, help="SQLite results store")
    p.add_argument("--sweep", help="only this sweep's runs (default: all)")
    p.add_argument("--out", default=f"{OUTPUT}/performance", help="output folder")
    p.add_argument(
        "--html",
        action="store_true",
        help="also write report.html: one self-contained interactive file (plotly, inline)",
    )
    p.set_defaults(command=cmd_report)

    for name, folder, func, helptext, minutes in (
        (
            "quality",
            "quality",
            cmd_quality,
            "estimation quality: scaling laws, uncertainty vs GTSAM, estimators vs truth",
            3,
        ),
        (
            "robust",
            "robust",
            cmd_robust,
            "robust estimation: error vs outlier fraction, timing vs GTSAM's GNC, detection",
            6,
        ),
        (
            "mpi-report",
            "mpi",
            cmd_mpi_report,
            "MPI: cost per step on 1 and 2 ranks, ping-pong, a model for clusters",
            1,
        ),
    ):
        p = sub.add_parser(
            name,
            help=helptext,
            description=f"Writes a report folder (about {minutes} minutes). The committed one "
            f"is regenerated with --out reports/{folder}.",
        )
        p.add_argument("--out", default=f"{OUTPUT}/{folder}", help="output folder")
        p.set_defaults(command=func)
    p = sub.add_parser("estimators", help="distributed estimators: iterations, rates, messages")
    p.add_argument("--out", default=f"{OUTPUT}/estimators", help="output folder")
    p.set_defaults(command=cmd_estimators)

    p = sub.add_parser("reproduce", help="the paper's Tables I-II and Figures 1-4")
    p.add_argument("--out", default=f"{OUTPUT}/paper", help="output folder")
    p.add_argument(
        "--draws", type=_at_least_one, default=200, help="seeds per random family (default 200)"
    )
    p.set_defaults(command=cmd_reproduce)
    for name, command in sub.choices.items():
        command.formatter_class = _HelpFormatter
        example = "\n".join(f"  {line}" for line in EXAMPLES[name])
        command.epilog = "\n\n".join(
            part for part in (command.epilog, f"example:\n{example}") if part
        )
    return parser


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Shows every option's default (unless its help says it already); epilogs as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        quiet = action.default in (None, False, [], argparse.SUPPRESS) or action.nargs == 0
        if quiet or "default" in text:
            return text
        return f"{text} (default: %(default)s)"

    def _split_lines(self, text: str, width: int) -> list[str]:
        import textwrap

        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


EXAMPLES: dict[str, tuple[str, ...]] = {
    "solvers": ("relest-opt solvers --options sigma-eta",),
    "check": ("relest-opt check pinv", "relest-opt check my_package.solver:Minres"),
    "datasets": ("relest-opt datasets",),
    "spectral": ("relest-opt spectral --graph circulant:36:1,2",),
    "solve": (
        "relest-opt solve --graph grid:30:30 --solver sigma-eta -o max_iter=5000",
        "relest-opt solve --measurements meas.csv --solver auto --output est.csv",
    ),
    "compare": ("relest-opt compare --graph ring:36 --accuracy high",),
    "uncertainty": ("relest-opt uncertainty --graph grid:30:30",),
    "diagnose": ("relest-opt diagnose --graph grid:30:30 --outliers 0.2",),
    "mpi": ("mpiexec -n 2 relest-opt mpi --graph grid:300:300 --solver heavy-ball",),
    "scaling": ("relest-opt scaling --family grid --sizes 100,1000 --solver cg",),
    "frameworks": ("relest-opt frameworks --out reports/frameworks",),
    "bench": (
        "relest-opt bench quick --dry-run",
        "relest-opt bench my-sweep.toml --store runs.sqlite --compare baseline.sqlite",
    ),
    "speed": (
        "relest-opt speed --grid-side 100 --expander-n 10000",
        "relest-opt speed --graph ba:100000:2 --graph delaunay:100000 --store hard.sqlite",
        "relest-opt speed --graph rgg:1000000:8 --methods auto,approx-chol-cg,approx-chol "
        "--sections exact,user",
    ),
    "report": (f"relest-opt report --store {STORE} --html",),
    "quality": ("relest-opt quality",),
    "robust": ("relest-opt robust",),
    "mpi-report": ("relest-opt mpi-report",),
    "estimators": ("relest-opt estimators",),
    "reproduce": ("relest-opt reproduce --draws 20",),
}


if __name__ == "__main__":
    sys.exit(main())
