"""Solvers that report their run's thread settings, or fail on the first try only
(tests/test_sweep.py)."""

import os

import relest_opt as ro
from relest_opt import Outcome, Solver


class Threads(Solver):
    name = "threads"
    backend = "numpy"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        x = ro.solve(problem, "sparse-direct").x
        env = os.environ
        info = {"omp": env.get("OMP_NUM_THREADS"), "blas": env.get("OPENBLAS_NUM_THREADS")}
        return Outcome(x=x, claimed_converged=True, backend_status="ok", info=info)


class Flaky(Threads):
    name = "flaky"

    def run(self, problem, model, options):
        flag = os.path.join(os.environ["FLAKY_DIR"], "tried")
        if not os.path.exists(flag):
            open(flag, "w").close()
            raise RuntimeError("first try fails")
        return super().run(problem, model, options)
