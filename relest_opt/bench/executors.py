"""Where a sweep's runs execute: local processes (the default) or a Dask cluster.

An executor is a callable taking a list of :class:`~relest_opt.bench.runner.Task` and yielding
their records as they finish. Either way each run is its own process
(:func:`relest_opt.bench.runner.run_isolated`): locally forked from a warm worker, on a Dask
worker a new interpreter that the task starts, so a crashing solver takes down its run, never
the worker.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed

from relest_opt.bench.runner import Task, WorkerPool, run_isolated
from relest_opt.core.errors import RelestError
from relest_opt.core.record import Record

Executor = Callable[[Sequence[Task]], Iterator[Record]]


def local(jobs: int = 1, warm: bool = True) -> Executor:
    """Runs on this machine, ``jobs`` at a time (1 keeps timings free of contention).

    With ``warm`` (the default) each run is forked from a warm worker of a
    :class:`~relest_opt.bench.runner.WorkerPool`, so a run pays a ``fork``, not an interpreter
    start and the imports; ``warm=False`` starts a new interpreter per run. Call
    ``execute.close()`` when done (the workers also end when this process does).
    """
    if jobs < 1:
        raise RelestError(f"--jobs must be >= 1, got {jobs}")
    workers = WorkerPool() if warm else None

    def run(task: Task) -> Record:
        return run_isolated(task, workers)

    def execute(tasks: Sequence[Task]) -> Iterator[Record]:
        if jobs == 1:
            for task in tasks:
                yield run(task)
            return
        with ThreadPoolExecutor(jobs) as pool:  # threads only wait: runs are processes
            for future in as_completed([pool.submit(run, t) for t in tasks]):
                yield future.result()

    execute.close = workers.close if workers else (lambda: None)  # type: ignore[attr-defined]
    return execute


def dask(scheduler: str) -> Executor:
    """Runs on the Dask cluster whose scheduler listens at ``scheduler`` (``tcp://host:port``).

    Workers need relest-opt installed (and the solvers' packages); results come back to this
    process, which writes the store. Call ``execute.close()`` when done (it closes the
    client). Needs ``pip install 'relest-opt[dask]'``.
    """
    try:
        from distributed import Client
    except ImportError:
        raise RelestError(
            "the dask executor needs dask.distributed: pip install 'relest-opt[dask]'"
        ) from None
    try:
        client = Client(scheduler, timeout=30)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise RelestError(
            f"cannot reach the Dask scheduler at {scheduler!r} ({exc}); give its address as "
            "tcp://HOST:PORT"
        ) from None

    def execute(tasks: Sequence[Task]) -> Iterator[Record]:
        from distributed import as_completed as dask_completed

        futures = [client.submit(run_isolated, task, pure=False) for task in tasks]
        for future in dask_completed(futures):
            yield future.result()

    execute.close = client.close  # type: ignore[attr-defined]  # the caller ends the session
    return execute
