"""The MPI run's watchdog: a rank that has waited on its peers for ``seconds`` ends the job.

:class:`Watched` stands for a communicator: every call made through it marks the rank as
*waiting* (since when, in which call, at which stage of the run) until the call returns, and
a daemon thread (:class:`Watchdog`) looks twice a second; when the rank has waited longer than
the limit, it prints one line naming the silent phase and calls ``MPI_Abort``, which ends every
rank of the job (``mpiexec`` exits with the code). A peer that died, stopped (``SIGSTOP``) or
loops without communicating is found this way; time a rank spends computing on its own never
counts.

The thread runs only while the main thread has released the GIL, which mpi4py's buffer calls
(``Allreduce``, ``Waitall``, ``Neighbor_alltoallv``) do and its pickled collectives
(``allreduce``, ``bcast``, ``gather``) do not: :meth:`Watched.allreduce` of one number is
therefore done as a buffer ``Allreduce`` (the same sum, min or max), and every other pickled
collective is preceded by an ``Ibarrier`` waited on with the GIL released, so that a rank
waits for the others where the watchdog can see it. The cost: two attribute stores and a
clock read per call, and one wake-up of the thread every half second (below what a timing of
an iteration resolves: docs/your-data.md).
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from typing import Any

DEFAULT_SECONDS = 60.0
POLL_SECONDS = 0.5
FORWARD_SECONDS = 0.5  # the line's time to reach mpiexec's stderr (lost once under load)
TIMEOUT_EXIT = 1  # the job ran and failed


class Watchdog:
    """The waiting state of this rank and the thread that aborts the job when it lasts."""

    def __init__(self, comm: Any, seconds: float, *, code: int = TIMEOUT_EXIT) -> None:
        self.comm, self.seconds, self.code = comm, float(seconds), code
        self.since: float | None = None  # when the current call began; None: not waiting
        self.call = ""
        self.stage = "the set-up"
        self.longest = 0.0  # the longest completed wait, seconds
        self._thread: threading.Thread | None = None
        self._stopped = threading.Event()

    def start(self) -> Watchdog:
        if self.seconds > 0 and self._thread is None:
            self._thread = threading.Thread(target=self._watch, name="relest-watchdog", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stopped.set()

    def _watch(self) -> None:
        poll = min(POLL_SECONDS, self.seconds / 4)
        while not self._stopped.wait(poll):
            since = self.since
            if since is not None and time.monotonic() - since > self.seconds:
                self.abort(time.monotonic() - since)

    def abort(self, waited: float) -> None:
        rank, size = self.comm.Get_rank(), self.comm.Get_size()
        with contextlib.suppress(OSError, ValueError):  # no stderr: abort all the same
            print(
                f"error: rank {rank} of {size} heard nothing from the other ranks for "
                f"{waited:.0f} s (waiting in MPI {self.call} during {self.stage}): a rank "
                f"stopped, died or hangs; aborting the job (--watchdog SECONDS sets the limit, "
                f"{self.seconds:g} s here; 0 turns it off)",
                file=sys.stderr,
                flush=True,
            )
        time.sleep(FORWARD_SECONDS)  # mpiexec forwards the line before MPI_Abort ends the job
        self.comm.Abort(self.code)
        os._exit(self.code)  # where MPI_Abort returns (seen with mpich): this rank ends

    def enter(self, call: str) -> None:
        self.call = call
        self.since = time.monotonic()

    def leave(self) -> None:
        since, self.since = self.since, None
        if since is not None:
            waited = time.monotonic() - since
            if waited > self.longest:
                self.longest = waited


class Watched:
    """A communicator whose calls the :class:`Watchdog` watches (module text); any attribute
    not defined here is the communicator's own, called under the watch."""

    def __init__(self, comm: Any, dog: Watchdog) -> None:
        import numpy as np
        from mpi4py import MPI

        self.comm, self.dog, self._mpi = comm, dog, MPI
        # the one-number buffers of allreduce and the ops it sends as a buffer
        self._float, self._int = np.empty(1, dtype=np.float64), np.empty(1, dtype=np.int64)
        self._ops = (MPI.SUM, MPI.MIN, MPI.MAX, MPI.LAND)
        self.Isend, self.Irecv = comm.Isend, comm.Irecv  # they return at once: not watched

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self.comm, name)
        if not callable(attribute) or name.startswith("Get_") or name in ("Abort", "Free"):
            return attribute
        return self._watched(name, attribute)

    def _watched(self, name: str, method: Any) -> Any:
        pickled = name[0].islower()  # bcast, gather, allgather...: no GIL released inside

        def call(*args: Any, **kwargs: Any) -> Any:
            dog = self.dog
            dog.enter(name)
            try:
                if pickled:
                    self.comm.Ibarrier().Wait()  # wait for the peers with the GIL released
                result = method(*args, **kwargs)
            finally:
                dog.leave()
            return Watched(result, dog) if isinstance(result, self._mpi.Comm) else result

        return call

    def allreduce(self, value: Any, op: Any = None) -> Any:
        """``comm.allreduce(value, op)``; one float, int or bool by a buffer ``Allreduce``."""
        MPI = self._mpi
        op = MPI.SUM if op is None else op
        kind = type(value)
        if kind is float:
            buffer, datatype = self._float, MPI.DOUBLE
        elif (kind is int and -(2**63) <= value < 2**63) or kind is bool:
            buffer, datatype = self._int, MPI.INT64_T
        else:
            return self._watched("allreduce", self.comm.allreduce)(value, op=op)
        if op not in self._ops:
            return self._watched("allreduce", self.comm.allreduce)(value, op=op)
        buffer[0] = value
        dog = self.dog
        dog.enter("allreduce")
        try:
            self.comm.Allreduce(MPI.IN_PLACE, [buffer, datatype], op=op)
        finally:
            dog.leave()
        result = buffer[0].item()
        return bool(result) if kind is bool else result

    def Waitall(self, requests: list) -> None:  # MPI's name
        dog = self.dog
        dog.enter("Waitall (halo exchange)")
        try:
            self._mpi.Request.Waitall(requests)
        finally:
            dog.leave()


def stage(comm: Any, text: str) -> None:
    """Name the run's current stage in the watchdog's message (no-op on a plain comm)."""
    if isinstance(comm, Watched):
        comm.dog.stage = text


def waitall(comm: Any, requests: list) -> None:
    """``MPI.Request.Waitall(requests)``, under the watch when ``comm`` is :class:`Watched`."""
    if isinstance(comm, Watched):
        comm.Waitall(requests)
        return
    from mpi4py import MPI

    MPI.Request.Waitall(requests)
