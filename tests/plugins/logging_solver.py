"""A solver that logs each run it does, to count them across benches (tests/test_sweep.py)."""

import os
import time

import relest_opt as ro
from relest_opt import Outcome, Solver


class Logs(Solver):
    name = "logs"
    backend = "numpy"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        with open(os.environ["RUN_LOG"], "a") as log:
            log.write(f"{problem.n} {problem.origin.get('seed')}\n")
        time.sleep(0.3)
        return Outcome(x=ro.solve(problem, "sparse-direct").x, claimed_converged=True)
