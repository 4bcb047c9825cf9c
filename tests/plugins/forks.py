"""Solvers that leave processes behind (tests/test_sweep.py): each writes the pids it
starts to the file ``$FORKS_LOG``, one a line. A run's whole process tree ends with it."""

import os
import time

import relest_opt as ro
from relest_opt import Outcome, Solver


def log(pid):
    with open(os.environ["FORKS_LOG"], "a") as handle:
        handle.write(f"{pid}\n")


def daemon():
    """A child in a session of its own and its grandchild, both sleeping; returns at once in
    the caller."""
    if os.fork() == 0:
        os.setsid()
        if os.fork() == 0:
            log(os.getpid())
            time.sleep(300)
            os._exit(0)
        log(os.getpid())
        time.sleep(300)
        os._exit(0)


class LeavesChildren(Solver):
    """Forks a child in its own session plus a grandchild, then returns the right answer."""

    name = "leaves-children"
    backend = "numpy"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        daemon()
        time.sleep(0.2)  # both have logged their pids
        x = ro.solve(problem, "sparse-direct").x
        return Outcome(x=x, claimed_converged=True, backend_status="ok")


class LeavesChildrenAndHangs(LeavesChildren):
    """Forks a child in its own session plus a grandchild, then runs past its time limit."""

    name = "leaves-children-and-hangs"

    def run(self, problem, model, options):
        daemon()
        time.sleep(600)
