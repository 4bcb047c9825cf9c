"""A steady solver and one slowed by ``SLOWDOWN`` seconds, for the regression gate
(tests/test_gate.py)."""

import os
import time
from typing import ClassVar

from relest_opt import Outcome, Solver, options
from relest_opt.core.linalg import GroundedFactorization


class Steady(Solver):
    name = "steady"
    schema: ClassVar[dict] = {"pause": options.Positive(0.02, "seconds")}

    def build(self, problem, opts):
        return GroundedFactorization(problem.normal.L)

    def run(self, problem, model, opts):
        time.sleep(opts["pause"] + self.extra())
        return Outcome(
            x=model.solve(0.5 * problem.normal.xt), claimed_converged=True, backend_status="ok"
        )

    def extra(self):
        return 0.0


class Slow(Steady):
    name = "slow"

    def extra(self):
        return float(os.environ.get("SLOWDOWN", "0"))
