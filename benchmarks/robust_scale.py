"""Robust estimation at scale (issue 32, item 4): ``python benchmarks/robust_scale.py SPEC
[--inner NAME] [--solvers irls,cycle-tls]``.

On ``SPEC`` (seed 0) with 20% of the measurements gross outliers (``Problem.simulate(...,
outliers=0.2)``), each solver in its own turn, one thread (set ``OMP_NUM_THREADS=1
OPENBLAS_NUM_THREADS=1``): its wall and CPU seconds, the core's status, and its error over
the clean least-squares error (RMS over the nodes, mean removed) over every node and over the
identifiable ones (``bench.measures.robust.identifiable``: the report's measure), and the
process's peak resident memory after it. ``irls`` runs the Huber loss (its default), and every
solver takes ``inner`` as its weighted least-squares solver (default ``sparse-direct``, the
solvers' own; ``approx-chol-cg`` at 10^6 nodes, where 50 SuperLU factorizations do not fit a
session). One JSON line per solver on standard output, then the whole. Numbers, not
assertions (``tests/test_robust.py`` holds the claims); the figures of 2026-12-22 are in
``benchmarks/robust_scale.md``.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np


def main(argv: list[str]) -> None:
    import relest_opt as ro
    from relest_opt.bench.measures.robust import identifiable
    from relest_opt.core.robust import TUNING, noise_scale
    from relest_opt.graphs import index_from_spec

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("spec")
    parser.add_argument("--inner", default="sparse-direct")
    parser.add_argument("--solvers", default="irls,cycle-tls")
    args = parser.parse_args(argv)

    started = time.perf_counter()
    index = index_from_spec(args.spec)
    clean = ro.Problem.simulate(index, seed=0)
    dirty = ro.Problem.simulate(index, seed=0, outliers=0.2)
    truth = dirty.true_states
    known = identifiable(dirty, TUNING["tls"] * noise_scale(dirty))

    def rms(x: np.ndarray, mask: np.ndarray | None = None) -> float:
        e = x - truth if mask is None else (x - truth)[mask]
        return float(np.sqrt(np.mean((e - e.mean()) ** 2)))

    reference = ro.solve(clean, args.inner).x
    out: dict = {
        "spec": args.spec,
        "n": dirty.n,
        "measurements": dirty.n_measurements,
        "inner": args.inner,
        "unidentifiable": int((~known).sum()),
        "clean": rms(reference),
        "clean_identifiable": rms(reference, known),
        "set_up_s": time.perf_counter() - started,
    }
    for name in args.solvers.split(","):
        wall, cpu = time.perf_counter(), time.process_time()
        solution = ro.solve(dirty, name, inner=args.inner)
        row = {
            "solver": name,
            "s": time.perf_counter() - wall,
            "cpu_s": time.process_time() - cpu,
            "status": solution.status.value,
            "every": rms(solution.x) / out["clean"],
            "identifiable": rms(solution.x, known) / out["clean_identifiable"],
            "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
        out[name] = row
        print(json.dumps(row), flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:])
