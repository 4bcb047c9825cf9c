"""The schemes over MPI ranks (``reports/mpi/``): a measurement that runs ``mpiexec`` itself
inside the isolated run (a step's cost on RANKS ranks, ping-pong), leaving no process behind
when the run is killed.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from relest_opt.bench.measures.base import Measurement, Reference
from relest_opt.core import options as opt
from relest_opt.core.errors import InvalidProblem


# ---------------------------------------------------------------------- MPI
@dataclass(frozen=True)
class Drawn:
    """What a run that builds no problem (``Measure.problem = False``) hands its measurement:
    the graph spec, the seed and the family's problem keys."""

    spec: str
    seed: int
    problem: Mapping[str, Any]


def _bin(name: str) -> str:
    import sys

    return str(Path(sys.executable).with_name(name))


RANK = (
    "import sys; sys.path.pop(0); from relest_opt.bench.measures.mpi import mpi_rank; "
    "mpi_rank(sys.argv[1:])"
)


RUN_PID = "RELEST_OPT_RUN_PID"  # the run's process, which every rank watches


def mpi_rank(argv: list[str]) -> None:
    """A rank of a measured MPI run: ``cli ARGS`` (``relest-opt ARGS``) or ``module NAME``
    (``python -m NAME``).
    Hydra starts the ranks (and their proxy) in sessions of their own, out of reach of the
    runner's kill of the run's process group, so each rank watches the run's process and
    kills itself within half a second once that is gone."""
    import os
    import runpy
    import signal
    import sys
    import threading

    watched = int(os.environ[RUN_PID])

    def watch() -> None:
        while True:
            time.sleep(0.5)
            try:
                os.kill(watched, 0)
            except ProcessLookupError:
                os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, daemon=True).start()
    kind, *rest = argv
    module, args = (rest[0], rest[1:]) if kind == "module" else ("relest_opt", rest)
    sys.argv = [module, *args]  # as ``python -m MODULE ARGS`` (the command line: relest_opt)
    runpy.run_module(module, run_name="__main__", alter_sys=True)


def _mpiexec(ranks: int, rank: list[str]) -> str:
    """``mpiexec -n RANKS`` of a rank command (:func:`mpi_rank`) with BLAS/OpenMP pinned to
    one thread, its stdout. mpiexec stays in the run's process group (the runner kills that
    group when the run's time is up) and dies with the run's process
    (``PR_SET_PDEATHSIG``); the ranks watch the run's process (:func:`mpi_rank`). No timeout
    of its own: the run's limit is the one (a shorter one here would race the runner's)."""
    import os
    import signal
    import subprocess
    import sys

    from relest_opt.bench.environment import THREAD_VARIABLES

    def die_with_the_run() -> None:
        try:
            import ctypes

            ctypes.CDLL(None).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - not Linux
            pass

    env = {**os.environ, **dict.fromkeys(THREAD_VARIABLES, "1"), RUN_PID: str(os.getpid())}
    command = [_bin("mpiexec"), "-n", str(ranks), sys.executable, "-c", RANK, *rank]
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=die_with_the_run,  # safe: the run's process has no other threads
    )
    out, err = process.communicate()  # the run's time limit ends it (the runner's kill)
    if not out.strip():
        raise InvalidProblem(f"mpiexec {' '.join(rank[:3])} ... gave nothing: {err[-300:]}")
    return out


def mpi_step(
    problem: Drawn, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """``mpiexec -n RANKS relest-opt mpi`` on the run's graph spec and seed: ``solver`` with
    ``solver_options`` (a fixed number of steps: ``max_iter`` with a tolerance it never
    reaches; or a solve to its tolerance, judged by the core over the ranks), BLAS/OpenMP
    pinned to one thread; the seconds, messages and bytes per step (the largest rank's), the
    edge cut, the set-up time, every rank's peak memory, the status and the error bound.
    With ``output`` every rank writes its part of the estimate (``--output``, a temporary
    folder), each part checked against the index (SHA-256, rows) and then removed. The ranks
    build their parts of the problem; this run builds none (``Measure.problem``)."""
    import json
    import shutil
    import tempfile

    settings = MPI.merge(options)
    rank = ["cli", "mpi", "--graph", problem.spec, "--seed", str(problem.seed)]
    rank += ["--solver", settings["solver"], "--json"]
    for key, value in settings["solver_options"].items():
        rank += ["-o", f"{key}={value}"]
    folder = Path(tempfile.mkdtemp(prefix="relest-mpi-")) if settings["output"] else None
    try:
        if folder is not None:
            rank += ["--output", str(folder / "estimate")]
        report = json.loads(_mpiexec(settings["ranks"], rank))
        written = None if folder is None else check_parts(folder / "estimate", report["n"])
    finally:
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
    costs = report["mpi"]
    info = {
        "n": report["n"],
        "edges": report.get("edges"),
        "ranks": settings["ranks"],
        "solver": settings["solver"],
        "steps": report["iterations"],
        "status": report["status"],
        "residual": report["residual"],
        "error_bound": report["error_bound"],
        "bound_steps": (report["info"].get("certificate") or {}).get("steps"),
        "solve_s": report["solve_time"],
        "seconds_per_step": costs["seconds_per_iteration"],
        "messages_per_step": max(costs["messages_per_iteration_per_rank"]),
        "bytes_per_step": max(costs["bytes_per_iteration_per_rank"]),
        "edge_cut": costs["edge_cut"],
        "set_up_s": report["build_time"],
        "peak_mib": max(costs["peak_mib_per_rank"]),
        "peak_mib_per_rank": costs["peak_mib_per_rank"],
        "structure": costs.get("structure"),
        "output_mib": written,
    }
    return Measurement(None, info)


def check_parts(folder: Path, n: int) -> float:
    """The MiB of the estimate's parts in ``folder`` (``relest-opt mpi --output``), each read
    in chunks and checked against the index (its SHA-256 and rows); refused unless the parts
    hold the ``n`` nodes."""
    import hashlib
    import json

    index_file = folder / "index.json"  # written last by rank 0 (relest-opt mpi --output)
    if not index_file.is_file():
        raise InvalidProblem(f"{folder} has no index.json: the run did not finish writing")
    index, rows, size = json.loads(index_file.read_text(encoding="utf-8")), 0, 0
    for part in index["parts"]:
        digest, lines = hashlib.sha256(), 0
        with open(folder / part["file"], "rb") as handle:
            for chunk in iter(lambda: handle.read(1 << 24), b""):
                digest.update(chunk)
                lines += chunk.count(b"\n")
                size += len(chunk)
        if digest.hexdigest() != part["sha256"] or lines - 1 != part["rows"]:
            raise InvalidProblem(f"{part['file']}: not the part its index names")
        rows += part["rows"]
    if rows != n:
        raise InvalidProblem(f"the parts hold {rows} nodes of {n}")
    return size / 2**20


def mpi_pingpong(
    problem: Drawn, solver: None, options: Mapping[str, Any], reference: Reference
) -> Measurement:
    """MPI's latency and bandwidth between two ranks on this machine
    (``mpiexec -n 2 python -m relest_opt.parallel.pingpong``); the run's graph is a token."""
    import json

    PINGPONG.merge(options)
    rank = ["module", "relest_opt.parallel.pingpong"]
    return Measurement(None, json.loads(_mpiexec(2, rank)))


MPI = opt.Schema(
    "measurement mpi-step",
    {
        "ranks": opt.Count(2, "MPI processes", low=1),
        "solver": opt.Text("sigma-eta", "the distributed scheme (relest-opt mpi --solver)"),
        "solver_options": opt.Table({}, "its options (relest-opt mpi -o)"),
        "output": opt.Flag(False, "every rank writes its part (--output), checked, removed"),
    },
)


PINGPONG = opt.Schema("measurement mpi-pingpong", {})
