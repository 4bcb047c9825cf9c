"""``relest-opt bench``: run a sweep definition into a results store (resuming what is
there), optionally then the regression gate against a baseline store (exit 1 on a
regression)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from relest_opt.cli import arguments, helpers

NAME = "bench"
HELP = "run a sweep definition into a results store"
EXAMPLES = (
    "relest-opt bench quick --dry-run",
    "relest-opt bench my-sweep.toml --store runs.sqlite --compare baseline.sqlite",
)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "definition",
        nargs="?",
        default="quick",
        help="a sweep .toml, or a shipped name (quick, full, backends); default quick",
    )
    arguments.store(parser)
    arguments.json_flag(parser)
    parser.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="where runs execute: forked from warm local workers, or on a Dask cluster",
    )
    parser.add_argument("--scheduler", help="Dask scheduler address for --executor dask")
    parser.add_argument("--jobs", type=int, default=1, help="local runs at a time (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--compare",
        metavar="BASELINE",
        help="regression gate: then compare with this store's runs of the sweep; exit 1 if "
        "a run got slower (relative to the sweep) or less accurate",
    )
    parser.add_argument(
        "--slower",
        type=float,
        default=1.5,
        help="--compare: the slowdown a run may show (default %(default)s)",
    )
    parser.add_argument(
        "--absolute",
        action="store_true",
        help="--compare: raw time ratios, not normalised by the sweep's median",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="check the definition, print the plan, run nothing"
    )
    parser.add_argument(
        "--retry",
        action="store_true",
        help="run again what timed out, crashed or failed (finished answers are kept)",
    )


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench import executors
    from relest_opt.bench.store import ResultStore
    from relest_opt.bench.sweep import load_definition

    definition = load_definition(args.definition)  # every entry checked before any run
    baseline = _baseline(definition.name, args) if args.compare else None  # before the sweep
    if args.dry_run:
        _plan(definition, args)
        return 0
    if args.executor == "dask":
        if not args.scheduler:
            raise helpers.UsageError("--executor dask needs --scheduler ADDRESS (tcp://host:port)")
        execute = executors.dask(args.scheduler)
    else:
        execute = executors.local(args.jobs)
    store = ResultStore(args.store)
    try:
        summary = _run(definition, store, execute, args)
    finally:
        getattr(execute, "close", lambda: None)()
    code = 0
    if baseline is not None:
        code, summary["gate"] = _gate(definition.name, store, baseline, args)
    if args.json:
        helpers.print_json(summary)
    return code


SECONDS_PER_WORK = 1.0  # a unit of work, where the store has no run of the sweep yet


def _plan(definition: Any, args: argparse.Namespace) -> None:
    """What ``--dry-run`` promises: the runs per solver entry and graph family, their sizes,
    how many the store already holds, and a rough time (:func:`_run_work` units, at the rate
    the sweep's finished runs in the store took, else :data:`SECONDS_PER_WORK`, over the
    ``--jobs``)."""
    from collections import Counter

    from relest_opt.bench.store import ResultStore
    from relest_opt.kit.tables import format_table

    tasks = definition.tasks()
    stored = ResultStore(args.store).records(definition.name) if Path(args.store).is_file() else []
    done = {r.key for r in stored}
    todo = [t for t in tasks if t.key not in done]
    print(
        f"sweep {definition.name} ({definition.source}): {len(tasks)} runs of "
        f"{len(definition.solvers)} solver entries on {len(definition.graphs)} graph "
        f"families; {len(tasks) - len(todo)} already in {args.store}, {len(todo)} to do; "
        "checked, nothing run"
    )
    by_entry = Counter((t.label, t.family) for t in todo)
    sizes: dict[tuple[str, str], set[int]] = {}
    for t in todo:
        sizes.setdefault((t.label, t.family), set()).add(t.size)
    rows = [[label, family, runs, ", ".join(map(str, sorted(sizes[label, family])))]
            for (label, family), runs in by_entry.items()]  # fmt: skip
    if rows:
        print(format_table(["solver", "family", "runs", "sizes"], rows))
    rate, basis = SECONDS_PER_WORK, "a rough model; 0.2-1.5 s a unit on the shipped sweeps"
    measured = [(r.wall_time, _run_work(r.size)) for r in stored if r.wall_time and r.size]
    if measured:  # this sweep's own finished runs say how long a unit takes here
        rate = sum(w for w, _ in measured) / sum(u for _, u in measured)
        basis = f"at {rate:.2g} s a unit, as {len(measured)} finished runs in the store took"
    units = sum(_run_work(t.size) for t in todo)
    seconds = rate * units / max(args.jobs, 1)
    print(
        f"estimated time: about {_duration(seconds)} ({units:.0f} units of work: a process "
        f"start per run plus its size over 2 x 10^4 nodes; {basis})"
    )


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def _run(definition: Any, store: Any, execute: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The sweep's pending runs, with a progress bar that counts work, not runs: runs go
    smallest first, and a run costs about a process start plus time in proportion to its
    size, so an ETA from run counts comes out low."""
    from tqdm import tqdm

    from relest_opt.bench.sweep import pending, run_sweep

    total = len(definition.tasks())
    waiting = pending(definition, store, retry=args.retry)
    todo = len(waiting)
    helpers.unreadable(store)
    if todo:
        store.check_writable()  # a read-only store is refused before the first run
    helpers.log(
        f"sweep {definition.name} ({definition.source}): {total} runs, {total - todo} already "
        f"in {store.path}, {todo} to do"
    )
    failures, finished, left = 0, 0, []
    # whole tenths of a process start: integers, so the bar's count adds up exactly
    work = {task.key: max(round(10 * _run_work(task.size)), 1) for task in waiting}
    bar_options = {"unit": "work", "file": sys.stderr, "disable": args.quiet}
    with tqdm(total=sum(work.values()), **bar_options) as bar:

        def progress(record: Any) -> None:
            nonlocal failures, finished
            failures += not record.success
            finished += 1
            bar.set_postfix_str(
                f"{finished}/{todo} runs; {record.label} {record.family} n={record.n}: "
                f"{record.status}"
            )
            bar.update(work.get(record.key, 10))

        run_sweep(definition, store, execute, progress=progress, retry=args.retry, left=left)
    helpers.log(  # the runs this bench did itself: another bench on the store did the rest
        f"done: {len(store)} runs in {store.path}; this bench did {finished} of the {todo} to "
        f"do, {failures} of them did not succeed (see relest-opt report)"
    )
    if left:
        helpers.log(
            f"{len(left)} runs were held by another bench on this store and left to it; run "
            "this command again once it is done to pick up any it did not finish"
        )
    return {
        "sweep": definition.name,
        "store": str(store.path),
        "runs": total,
        "already": total - todo,
        "to_do": todo,
        "done_by_this_bench": finished,
        "not_succeeded": failures,
        "left_to_another_bench": len(left),
        "in_store": len(store),
    }


def _run_work(size: int) -> float:
    """A run's expected cost in units of one process start: the start, plus its size (a run
    on 2 x 10^4 nodes costs about one more start on the machines measured)."""
    return 1.0 + size / 2e4


def _baseline(sweep: str, args: argparse.Namespace) -> list[Any]:
    """``--compare``'s runs of the sweep, checked before the sweep starts."""
    from relest_opt.bench.store import ResultStore

    if not Path(args.compare).is_file():
        raise helpers.UsageError(f"--compare {args.compare}: no such results store")
    baseline = ResultStore(args.compare).records(sweep)
    if not baseline:
        raise helpers.UsageError(f"--compare {args.compare} holds no runs of sweep {sweep!r}")
    return baseline


def _gate(
    sweep: str, store: Any, baseline: list[Any], args: argparse.Namespace
) -> tuple[int, dict[str, Any]]:
    """``--compare BASELINE``: this sweep's runs against the baseline's (bench/gate.py)."""
    from relest_opt.bench import gate
    from relest_opt.kit.tables import format_table

    result = gate.compare(
        store.records(sweep), baseline, slower=args.slower, absolute=args.absolute
    )
    paired = sum(p.verdict != "new" for p in result.pairings)
    verdict = {
        "baseline": str(args.compare),
        "paired": paired,
        "scale": result.scale,
        "passed": result.passed,
        "regressions": [dataclasses.asdict(p) for p in result.regressions],
    }
    if args.json:
        return (0 if result.passed else 1), verdict
    print(
        f"gate: {paired} runs paired with {args.compare} (times normalised by the median "
        f"ratio {result.scale:.3g}{', not' if args.absolute else ''}); "
        f"{len(result.regressions)} regression(s) beyond {args.slower:g}x or in accuracy"
    )
    if result.regressions:
        rows = [
            [p.label, p.graph, p.verdict, p.baseline_status, p.status, p.baseline_time, p.time,
             p.ratio, _interval(p)]
            for p in result.regressions
        ]  # fmt: skip
        headers = ["solver", "graph", "verdict", "was", "now", "was s", "now s", "ratio",
                   "repeats allow"]  # fmt: skip
        print(format_table(headers, rows))
    return (0 if result.passed else 1), verdict


def _interval(pairing: Any) -> str:
    """The lowest and highest normalised ratio the repeats allow (a run is slower only when
    even the lowest exceeds the threshold)."""
    if pairing.low is None or pairing.high is None:
        return ""
    return f"{pairing.low:.3g}-{pairing.high:.3g}"
