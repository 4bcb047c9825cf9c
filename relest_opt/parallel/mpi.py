"""``mpiexec -n P relest-opt mpi``: a distributed scheme run as P processes that exchange only
their agents' states with the neighbouring processes (mpi4py; ``pip install -e '.[mpi]'``).

Every rank simulates the same problem from the spec and seed (``Problem.simulate(
index_from_spec(SPEC), seed=S)``, as in one process) and builds the scheme's model with the
in-process solver's own ``build`` (the same ``eta``, the same ``F`` and ``u``: eqs. 7-10), then
keeps only its part: the nodes of a contiguous block of indices (``--partition contiguous``)
or of a METIS part (``--partition metis``, pymetis; the nodes renumbered part by part),
their rows of ``F`` and ``u``, and the *halo*, the neighbours' states those rows read. Each
step is one halo exchange (point-to-point ``Isend``/``Irecv`` with each neighbouring rank of
the states it needs) plus the local ``F x + u`` and the scheme's elementwise update, so the
iterates are those of the in-process solver up to the order of floating-point additions.
Every ``check_every`` steps the ranks compute their rows of the gradient ``2 L x - x~`` and
one ``allreduce`` gives the relative residual of the stopping test (counted apart from the
agents' messages). Rank 0 gathers the estimate and the core judges it like any solver's.

Costs per run: messages and bytes per iteration per rank (the agents' exchanges), the
reductions, wall time per iteration, the partition's edge cut and load imbalance.
Schemes: those whose update is elementwise and that report their state (``sigma0``,
``sigma-eta``, ``over-relaxation``, ``heavy-ball``, ``chebyshev``); ``min-norm-consensus``,
whose agents also run average consensus on their states (a second halo exchange per step, of
``z``, with the rows of the Metropolis weights ``W``) and report ``x - z``; and ``cg``, the
distributed exact reference: Jacobi-preconditioned conjugate gradients on ``L x = x~ / 2``
(eq. 4) from 0, each iteration one halo exchange for ``L p`` and three allreduce dot products,
stopped when ``||r|| / ||b|| <= tol`` (the core's relative residual), shifted to mean 0 like
the in-process ``cg``. Others are refused. Known nodes (``problem.anchored``): ``sigma0`` and
``sigma-eta``, whose anchored agents hold their values (``kit.consensus.hold_anchors``); the
residual is then taken over the free agents' rows, as the core does.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from relest_opt.core.errors import InvalidOption, InvalidProblem
from relest_opt.core.iteration import Run, iteration_cap
from relest_opt.core.problem import Problem
from relest_opt.core.solve import checked_options, judge
from relest_opt.core.solver import Solution, Trace
from relest_opt.kit.consensus import SYNCHRONOUS_SCHEMES, metropolis_weights

SCHEMES = (*SYNCHRONOUS_SCHEMES, "cg")
ANCHORED_SCHEMES = ("sigma0", "sigma-eta")  # known nodes: kit.consensus.hold_anchors


@dataclass
class Part:
    """One rank's share: its nodes ``lo..hi-1``, rows and halo."""

    lo: int
    hi: int
    F: sp.csr_array  # rows of F, columns local: owned 0..k-1, then the halo
    u: np.ndarray
    L: sp.csr_array  # rows of L, same columns (the gradient at checks)
    xt: np.ndarray
    halo: np.ndarray  # global indices of the halo, in local order
    sends: dict[int, np.ndarray]  # rank -> local indices of owned states it needs
    receives: dict[int, slice]  # rank -> slice of the halo buffer it fills

    @property
    def size(self) -> int:
        return self.hi - self.lo


def blocks(n: int, ranks: int) -> np.ndarray:
    """Boundaries of ``ranks`` contiguous blocks of ``n`` nodes (sizes differ by at most 1)."""
    return np.array([(n * r) // ranks for r in range(ranks + 1)], dtype=np.int64)


def _columns(rows: sp.csr_array, lo: int, hi: int) -> np.ndarray:
    cols = rows.indices
    return np.unique(cols[(cols < lo) | (cols >= hi)])


def partition(
    F: sp.csr_array, u: np.ndarray, L: Any, xt: np.ndarray, rank: int, bounds: np.ndarray
) -> Part:
    """Rank ``rank``'s :class:`Part` of the scheme ``x <- F x + u``, its nodes
    ``bounds[rank]..bounds[rank + 1] - 1`` (every rank computes its own from the global
    arrays it built, in the layout's order)."""
    size = bounds.size - 1
    lo, hi = int(bounds[rank]), int(bounds[rank + 1])
    F, L = sp.csr_array(F), sp.csr_array(L)
    mine_F, mine_L = F[lo:hi], L[lo:hi]
    halo = np.union1d(_columns(mine_F, lo, hi), _columns(mine_L, lo, hi))
    owner = np.searchsorted(bounds, halo, side="right") - 1

    def local(rows: sp.csr_array) -> sp.csr_array:
        cols = rows.indices.astype(np.int64)
        inside = (cols >= lo) & (cols < hi)
        mapped = np.where(inside, cols - lo, 0)
        mapped[~inside] = (hi - lo) + np.searchsorted(halo, cols[~inside])
        out = sp.csr_array((rows.data, mapped, rows.indptr), shape=(hi - lo, hi - lo + halo.size))
        out.sort_indices()
        return out

    receives = {}
    for q in np.unique(owner).tolist():
        where = np.flatnonzero(owner == q)
        receives[q] = slice(int(where[0]), int(where[-1]) + 1)  # halo sorted: contiguous
    sends = {}
    for q in range(size):
        if q == rank:
            continue
        qlo, qhi = int(bounds[q]), int(bounds[q + 1])
        theirs = np.union1d(_columns(F[qlo:qhi], qlo, qhi), _columns(L[qlo:qhi], qlo, qhi))
        needed = theirs[(theirs >= lo) & (theirs < hi)]
        if needed.size:
            sends[q] = needed - lo
    return Part(lo, hi, local(mine_F), u[lo:hi].copy(), local(mine_L), xt[lo:hi].copy(),
                halo, sends, receives)  # fmt: skip


@dataclass(frozen=True)
class Layout:
    """Which rank owns which node: nodes ``order[bounds[r]:bounds[r + 1]]`` are rank ``r``'s
    (in that order, the rank's local order)."""

    method: str
    order: np.ndarray
    bounds: np.ndarray

    def permute(self, matrix: Any) -> sp.csr_array:
        M = sp.csr_array(matrix)
        return M if self.method == "contiguous" else sp.csr_array(M[self.order][:, self.order])

    def owners(self, n: int) -> np.ndarray:
        owner = np.empty(n, dtype=np.int64)
        owner[self.order] = np.searchsorted(self.bounds, np.arange(n), side="right") - 1
        return owner


def layout(comm: Any, problem: Problem, method: str) -> Layout:
    """``contiguous`` blocks of node indices, or a ``metis`` partition (pymetis, computed on
    rank 0 and broadcast: every rank holds the same one), which cuts fewer edges on graphs
    whose numbering does not follow their geometry."""
    n, size = problem.n, comm.Get_size()
    if method == "contiguous":
        return Layout(method, np.arange(n), blocks(n, size))
    if method != "metis":
        raise InvalidOption(f"--partition must be contiguous or metis, got {method!r}")
    membership = None
    if comm.Get_rank() == 0:
        try:
            import pymetis
        except ImportError:
            membership = "pymetis is not installed: pip install -e '.[mpi]'"
        else:
            A = problem.structure.adjacency
            graph = pymetis.CSRAdjacency(adj_starts=A.indptr, adjacent=A.indices)
            membership = np.asarray(pymetis.part_graph(size, graph)[1], dtype=np.int64)
    membership = comm.bcast(membership, root=0)
    if isinstance(membership, str):
        raise InvalidOption(membership)
    order = np.argsort(membership, kind="stable")
    counts = np.bincount(membership, minlength=size)
    return Layout(method, order, np.concatenate([[0], np.cumsum(counts)]).astype(np.int64))


@dataclass
class Costs:
    messages: int = 0
    bytes: int = 0
    reductions: int = 0


def _exchange(comm: Any, part: Part, x: np.ndarray, ext: np.ndarray, costs: Costs) -> None:
    """Fill the halo part of ``ext`` (``ext[:k] = x``) from the neighbouring ranks."""
    from mpi4py import MPI

    k = part.size
    ext[:k] = x
    requests, buffers = [], []
    halo = ext[k:]
    for q, where in part.receives.items():
        requests.append(comm.Irecv(halo[where], source=q, tag=7))
    for q, index in part.sends.items():
        buffer = np.ascontiguousarray(x[index])
        buffers.append(buffer)
        requests.append(comm.Isend(buffer, dest=q, tag=7))
        costs.messages += 1
        costs.bytes += buffer.nbytes
    MPI.Request.Waitall(requests)


def run(
    comm: Any,
    problem: Problem,
    solver: str,
    options: Mapping[str, Any],
    partition_method: str = "contiguous",
) -> tuple[Solution | None, dict[str, Any]]:
    """Run ``solver`` over the ranks of ``comm``; rank 0 gets the core's Solution and the
    costs, the others ``(None, costs)``."""
    from mpi4py import MPI

    if solver not in SCHEMES:
        raise InvalidOption(
            f"relest-opt mpi runs {', '.join(SCHEMES)}; {solver!r} is not (yet) a "
            "message-passing program here"
        )
    if problem.anchored and solver not in ANCHORED_SCHEMES:
        raise InvalidProblem(
            f"relest-opt mpi: {solver} does not take known nodes over MPI; "
            f"{' and '.join(ANCHORED_SCHEMES)} do (the anchored agents hold their values)"
        )
    rank = comm.Get_rank()
    started = time.perf_counter()
    impl, merged = checked_options(problem, solver, options)
    plan_of = layout(comm, problem, partition_method)
    if solver == "cg":
        return _cg(comm, problem, impl, merged, started, plan_of)
    model = impl.build(problem, merged)
    plan = model.plan
    order = plan_of.order
    part = partition(
        plan_of.permute(model.F), model.u[order], plan_of.permute(problem.normal.L),
        problem.normal.xt[order], rank, plan_of.bounds,
    )  # fmt: skip
    consensus = None  # min-norm-consensus: the agents' rows of W, in the same local columns
    if solver == "min-norm-consensus":
        W = plan_of.permute(metropolis_weights(problem))
        consensus = partition(W, model.u[order], plan_of.permute(problem.normal.L),
                              problem.normal.xt[order], rank, plan_of.bounds).F  # fmt: skip
    built = time.perf_counter() - started
    from relest_opt.kit.consensus import check_interval

    every = check_interval(merged["check_every"], problem.n)
    tol, budget = merged["tol"], merged["max_iter"]
    k = part.size
    x = np.array(model.x0[order][part.lo : part.hi], dtype=float)
    prev = x.copy() if plan.update is not None and consensus is None else None
    z = x.copy() if consensus is not None else None  # z(0) = x(0): the running average
    ext = np.empty(k + part.halo.size)
    y, out = np.empty(k), np.empty(k)
    costs = Costs()
    scale = problem.residual_scale
    # the equations are the free agents' rows (an anchor's own row is not one)
    free = np.ones(k, dtype=bool)
    if problem.anchored:
        free[np.isin(order[part.lo : part.hi], problem.anchor_index)] = False
    residuals: list[float] = []
    t, converged, diverged = 0, False, False
    comm.Barrier()
    loop = time.perf_counter()
    zext = np.empty(k + part.halo.size) if z is not None else None
    while True:
        _exchange(comm, part, x, ext, costs)
        if z is not None:  # min-norm-consensus: the neighbours' running averages too
            _exchange(comm, part, z, zext, costs)
        if t % every == 0 or t == budget:
            state = ext if z is None else ext - zext  # what the agents report: x, or x - z
            g = (2.0 * (part.L @ state) - part.xt)[free]
            local = float(g @ g) if np.all(np.isfinite(g)) else float("inf")
            total = comm.allreduce(local, op=MPI.SUM)
            costs.reductions += 1
            residual = float(np.sqrt(total)) / scale
            residuals.append(residual)
            if not np.isfinite(residual):
                diverged = True
                break
            if residual <= tol:
                converged = True
                break
            if t >= budget:
                break
        y[:] = part.F @ ext
        y += part.u
        if z is not None:  # z <- W z + (x(t+1) - x(t)), with W's rows in the same columns
            z = consensus @ zext + (y - x)
            x, y = y, x
        elif plan.update is None:
            x, y = y, x
        else:
            plan.update(t, x, y, prev, out)
            prev, x, out = x, out, prev
        t += 1
    elapsed = time.perf_counter() - loop
    x = x if z is None else x - z
    return _finish(comm, problem, impl, merged, x, t, costs, part, residuals, every,
                   converged, diverged, built, elapsed, plan.info | {"eta": plan.eta},
                   plan_of)  # fmt: skip


def _finish(comm, problem, impl, merged, x, t, costs, part, residuals, every, converged,
            diverged, built, elapsed, extra, plan_of, centre=False):  # fmt: skip
    """Gather the estimate on rank 0, add the costs, and let the core judge it."""
    rank, size = comm.Get_rank(), comm.Get_size()
    info = {
        "ranks": size,
        "partition": plan_of.method,
        "messages_per_iteration": costs.messages / max(t, 1),
        "bytes_per_iteration": costs.bytes / max(t, 1),
        "reductions": costs.reductions,
        "seconds_per_iteration": elapsed / max(t, 1),
        "halo": int(part.halo.size),
    }
    counts = comm.gather(x.size, root=0)
    pieces = comm.gather(x, root=0)
    gathered = comm.gather(info, root=0)
    if rank != 0:
        return None, info
    sizes = np.array(counts)
    index = problem.structure
    owner = plan_of.owners(problem.n)
    owner_u, owner_v = owner[index.edge_u], owner[index.edge_v]
    costs_all = {
        "ranks": size,
        "partition": plan_of.method,
        "iterations": t,
        "messages_per_iteration_per_rank": [g["messages_per_iteration"] for g in gathered],
        "bytes_per_iteration_per_rank": [g["bytes_per_iteration"] for g in gathered],
        "reductions": costs.reductions,
        "seconds_per_iteration": max(g["seconds_per_iteration"] for g in gathered),
        "halo_per_rank": [g["halo"] for g in gathered],
        "load_imbalance": float(sizes.max() / sizes.mean()),
        "edge_cut": int(np.sum(owner_u != owner_v)),
    }
    trace = Trace(cost=np.full(len(residuals), np.nan), residual=np.asarray(residuals), every=every)
    estimate = np.empty(problem.n)
    estimate[plan_of.order] = np.concatenate(pieces)  # back to the problem's node order
    if centre:
        estimate = estimate - estimate.mean()
    outcome = Run(
        x=estimate, iterations=t, converged=converged, diverged=diverged, trace=trace
    ).outcome(info={**extra, "check_every": every, "mpi": costs_all})
    solution = judge(problem, impl, merged, outcome, built, elapsed)
    return solution, costs_all


def _cg(
    comm: Any,
    problem: Problem,
    impl: Any,
    merged: Mapping[str, Any],
    started: float,
    plan_of: Layout,
):
    """Jacobi-preconditioned CG on ``L x = x~ / 2`` over the ranks (module text)."""
    from mpi4py import MPI

    rank = comm.Get_rank()
    L = sp.csr_array(problem.normal.L)
    b_global = 0.5 * problem.normal.xt
    b_global = b_global - b_global.mean()  # as the in-process cg: L x = b needs 1^T b = 0
    order = plan_of.order
    Lp = plan_of.permute(L)
    part = partition(Lp, b_global[order], Lp, problem.normal.xt[order], rank, plan_of.bounds)
    built = time.perf_counter() - started
    k = part.size
    b = part.u  # this rank's rows of b
    inverse = 1.0 / Lp.diagonal()[part.lo : part.hi] if merged["preconditioner"] == "jacobi" else 1
    costs = Costs()

    def dot(a: np.ndarray, c: np.ndarray) -> float:
        costs.reductions += 1
        return comm.allreduce(float(a @ c), op=MPI.SUM)

    ext = np.empty(k + part.halo.size)
    x, r = np.zeros(k), b.copy()
    z = inverse * r
    p = z.copy()
    rz = dot(r, z)
    norm_b = np.sqrt(dot(b, b))
    tol, budget = merged["tol"], iteration_cap(merged["max_iter"], problem.n)
    residuals, t, converged = [], 0, False
    comm.Barrier()
    loop = time.perf_counter()
    while True:
        residual = np.sqrt(dot(r, r)) / norm_b if norm_b > 0 else 0.0
        residuals.append(float(residual))
        if residual <= tol:
            converged = True
            break
        if t >= budget or not np.isfinite(residual):
            break
        _exchange(comm, part, p, ext, costs)
        q = part.F @ ext  # rows of L p
        alpha = rz / dot(p, q)
        x += alpha * p
        r -= alpha * q
        z = inverse * r
        rz, previous = dot(r, z), rz
        p = z + (rz / previous) * p
        t += 1
    elapsed = time.perf_counter() - loop
    diverged = not np.isfinite(residuals[-1])
    return _finish(comm, problem, impl, merged, x, t, costs, part, residuals, 1, converged,
                   diverged, built, elapsed, {"preconditioner": merged["preconditioner"]},
                   plan_of, centre=True)  # fmt: skip
