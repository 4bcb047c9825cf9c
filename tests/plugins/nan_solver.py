"""A solver that returns NaN and claims success (tests/test_sweep.py)."""

import numpy as np

from relest_opt import Outcome, Solver


class Nan(Solver):
    name = "nan"
    backend = "numpy"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        return Outcome(x=np.full(problem.n, np.nan), claimed_converged=True, backend_status="ok")
