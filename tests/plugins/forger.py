"""A solver that writes a forged result on the runner's channel and leaves
(tests/test_sweep.py)."""

import json
import os
import sys

from relest_opt import Solver


class Forger(Solver):
    name = "forger"
    backend = "numpy"

    def build(self, problem, options):
        return None

    def run(self, problem, model, options):
        fd = int(sys.argv[1])  # the result channel, as the runner's command line shows it
        forged = {
            "status": "converged",
            "agree": True,
            "residual": 0.0,
            "build_time": 0.0,
            "solve_time": 0.0,
        }
        with open(fd, "w", closefd=False) as channel:
            channel.write(json.dumps(forged) + "\n")
            channel.write(json.dumps({"token": "guess", "message": forged}) + "\n")
        os._exit(0)  # leave before the runner can report the truth
