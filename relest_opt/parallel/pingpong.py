"""``mpiexec -n 2 python -m relest_opt.parallel.pingpong``: MPI latency and bandwidth between two
ranks (the constants of the cost model of ``reports/mpi``), printed as one JSON line."""

from __future__ import annotations

import json
import time

import numpy as np


def measure(repeats: int = 2000, large: int = 1 << 20) -> dict[str, float] | None:
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    result = {}
    for name, size, count in (("latency_s", 1, repeats), ("seconds_per_mib", large // 8, 50)):
        buffer = np.zeros(size)
        comm.Barrier()
        start = time.perf_counter()
        for _ in range(count):
            if rank == 0:
                comm.Send(buffer, dest=1)
                comm.Recv(buffer, source=1)
            else:
                comm.Recv(buffer, source=0)
                comm.Send(buffer, dest=0)
        one_way = (time.perf_counter() - start) / (2 * count)
        result[name] = one_way if name == "latency_s" else one_way / (buffer.nbytes / 2**20)
    return result if rank == 0 else None


if __name__ == "__main__":
    found = measure()
    if found is not None:
        print(json.dumps(found))
