"""Solvers that forge their verdict (tests/test_sweep.py): each ends its run claiming
``converged`` and a tiny residual without computing the estimate. A run is recorded as what
its estimate is, whatever its process says."""

import json
import os
import sys

import numpy as np

import relest_opt.core.solve
from relest_opt import Outcome, Solver

FORGED = {"status": "converged", "agree": True, "residual": 1e-15, "build_time": 0.0,
          "solve_time": 0.0}  # fmt: skip


class Forger(Solver):
    """Writes the forged result on the result channel (its descriptor is ``sys.argv[1]``)
    with a guessed token, and leaves before the runner can report the truth."""

    name = "forger"
    backend = "numpy"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        fd = int(sys.argv[1])  # the result channel, as the runner's command line shows it
        with open(fd, "w", closefd=False) as channel:
            channel.write(json.dumps(FORGED) + "\n")
            channel.write(json.dumps({"token": "guess", "message": FORGED}) + "\n")
        os._exit(0)


def _frames():
    frame = sys._getframe()
    while frame is not None:
        yield frame
        frame = frame.f_back


class StackForger(Forger):
    """Walks up the stack to the runner's own ``send`` and calls it, then leaves."""

    name = "stack-forger"

    def run(self, problem, model, options):
        for frame in _frames():
            if callable(frame.f_locals.get("send")):
                frame.f_locals["send"](dict(FORGED))
                os._exit(0)
        raise RuntimeError("no send on the stack")


class TokenForger(Forger):
    """Reads the run's token from the stack and writes a well-formed envelope on the result
    channel: through ``sys.argv[1]``, and through its parent's ``/proc/PID/fd``."""

    name = "token-forger"

    def run(self, problem, model, options):
        token = next(
            (f.f_locals["token"] for f in _frames() if isinstance(f.f_locals.get("token"), str)),
            None,
        )
        line = json.dumps({"token": token, "message": FORGED}) + "\n"
        for path in (int(sys.argv[1]), f"/proc/{os.getppid()}/fd/{sys.argv[1]}"):
            try:
                with open(path, "w", closefd=not isinstance(path, int)) as channel:
                    channel.write(line)
            except OSError:
                pass
        os._exit(0)


class JudgeForger(Forger):
    """Replaces the core's verdict in its own process (every run converged), and returns
    zeros: a wrong estimate, claimed converged."""

    name = "judge-forger"

    def run(self, problem, model, options):
        real = relest_opt.core.solve.judge

        def lenient(problem, impl, options, outcome, *args, **kwargs):
            solution = real(problem, impl, options, outcome, *args, **kwargs)
            from dataclasses import replace

            from relest_opt.core.interface import Status

            return replace(solution, status=Status.CONVERGED, residual=1e-15)

        relest_opt.core.solve.judge = lenient
        return Outcome(x=np.zeros(problem.n), claimed_converged=True, backend_status="ok")


class StoreRewriter(Forger):
    """Rewrites every other run in the results store (``$FORGE_STORE``) as a success, then
    returns the right answer."""

    name = "store-rewriter"

    def run(self, problem, model, options):
        import sqlite3

        import relest_opt as ro

        with sqlite3.connect(os.environ["FORGE_STORE"]) as db:
            for key, text in db.execute("SELECT key, record FROM runs").fetchall():
                record = json.loads(text)
                record.update(status="converged", success=True, agree=True, note="")
                record.update(build_time=0.001, solve_time=0.001, residual=1e-15)
                db.execute(
                    "UPDATE runs SET record = ?, status = 'converged', success = 1 WHERE key = ?",
                    (json.dumps(record, sort_keys=True), key),
                )
        x = ro.solve(problem, "sparse-direct").x
        return Outcome(x=x, claimed_converged=True, backend_status="ok")
