"""``Stream``: measurements arriving one by one, the estimate and chosen nodes' variances kept
current (issue 34, first slice: scalar states, no anchors, no removal).

A stream holds every measurement received so far as growing arrays; after any
:meth:`Stream.add` its :meth:`~Stream.estimate` is the least-squares estimate of all of them,
judged by the core exactly as :func:`relest_opt.solve` judges a batch run
(:func:`relest_opt.core.solve.judge`: status, residual, certified error bound), and
:meth:`~Stream.uncertainty` is ``ro.uncertainty(problem, method="exact")`` of the batch
problem, for the nodes asked.

Method (``solver="incremental"``, the default)
-----------------------------------------------
Preconditioned conjugate gradients on the grounded normal equations ``L_FF x_F = x~_F / 2``
(one node ``g``, the largest-degree node of the first factorization, held at its value:
the solution set is ``x + c 1``), warm started from the previous estimate; new nodes start
at the mean of the estimate. The preconditioner is a sparse LU of ``L_FF`` as it was at the
last *refresh* (:class:`~relest_opt.core.linalg.GroundedFactorization`), Jacobi (``1 /
degree``) on nodes that joined since. It is kept while it works: when a solve needs more
than ``refresh_after`` iterations, ``L`` is factored anew and the solve finishes with the
new factor (one or two iterations). Cost per update: assembling the batch problem from the
arrays (``O(m)``, vectorised: the core judges a :class:`~relest_opt.core.problem.Problem`),
``k`` PCG iterations of one Laplacian product and one pair of triangular solves each
(``O(m + nnz(factor))``; ``k`` is a handful while the factor is fresh), the core's check
(residual and error bound, ``O(m)`` a correction step), and, amortised, one sparse
factorization every time the factor has degraded. Any other registered solver name solves
the batch problem afresh on each :meth:`~Stream.estimate` through :func:`relest_opt.solve`.
"""

from __future__ import annotations

import time
from collections.abc import Hashable, Iterable, Sequence
from typing import Any

import numpy as np

from relest_opt.core.errors import InvalidProblem
from relest_opt.core.interface import DEFAULT_RESIDUAL_TOL, Outcome, Solution, Solver
from relest_opt.core.linalg import GroundedFactorization, safe_norm
from relest_opt.core.problem import Problem

INCREMENTAL = "incremental"
REFRESH_AFTER = 25  # PCG iterations beyond which the factor is refreshed
MAX_ITER = 2000  # PCG iterations before the solve gives up on the old factor
BLOCK = 256  # columns of G solved at once by uncertainty
MARGIN = 0.1  # PCG stops at this share of the tolerance: the core's residual has room


class _Incremental(Solver):
    """The stream's own solve, described to the core for its verdict (not registered: it
    needs the stream's state, so ``ro.solve`` cannot call it)."""

    name = INCREMENTAL
    summary = "warm-started PCG, sparse LU preconditioner refreshed when it degrades"
    backend = "scipy"

    def build(self, problem: Problem, options: Any) -> Any:  # pragma: no cover - not called
        raise NotImplementedError("the stream runs its own solve")

    def run(self, problem: Problem, model: Any, options: Any) -> Outcome:  # pragma: no cover
        raise NotImplementedError("the stream runs its own solve")


class Stream:
    """Least-squares estimation from relative measurements that arrive over time.

    ``problem``: measurements to start from (a scalar, unanchored :class:`Problem`; its node
    labels are the stream's first nodes). ``solver``: ``"incremental"`` (module text) or a
    registered solver name, run on the batch problem at each :meth:`estimate`. ``nodes``:
    node labels known before any measurement. ``tol``: the relative residual asked of the
    incremental solve (the core's default). ``refresh_after``: PCG iterations beyond which
    the incremental solve refactors.

    Examples
    --------
    >>> import relest_opt as ro
    >>> s = ro.Stream(nodes=["a", "b"])
    >>> s.add("a", "b", 1.0)
    >>> s.add(["b", "a"], ["c", "c"], [2.0, 2.9], nodes=["c"])
    >>> sol = s.estimate()
    >>> sol.converged, round(float(sol.x[2] - sol.x[0]), 3)
    (True, 2.933)
    """

    def __init__(
        self,
        problem: Problem | None = None,
        *,
        solver: str = INCREMENTAL,
        nodes: Iterable[Hashable] | None = None,
        tol: float = DEFAULT_RESIDUAL_TOL,
        refresh_after: int = REFRESH_AFTER,
        **options: Any,
    ) -> None:
        if not isinstance(solver, str):
            raise InvalidProblem(f"solver must be a solver name, got {type(solver).__name__}")
        if solver == INCREMENTAL and options:
            raise InvalidProblem(
                f"the incremental solve takes tol and refresh_after only, got {sorted(options)}"
            )
        if not (np.isfinite(tol) and tol > 0):
            raise InvalidProblem(f"tol must be a positive number, got {tol!r}")
        self.solver = solver
        self.options = dict(options)
        self.tol = float(tol)
        self.refresh_after = int(refresh_after)
        self._labels: list[Hashable] = []
        self._where: dict[Hashable, int] = {}
        self._m = 0
        self._src = np.empty(16, dtype=np.int64)
        self._dst = np.empty(16, dtype=np.int64)
        self._values = np.empty(16)
        self._weights = np.empty(16)
        self._problem: Problem | None = None  # the batch problem of what was received
        self._solution: Solution | None = None  # its estimate, once asked for
        self._x: np.ndarray | None = None  # the last incremental estimate (warm start)
        self._factor: GroundedFactorization | None = None
        self._factor_n = 0  # nodes the factor covers (those present at its refresh)
        self._factor_m = -1  # measurements it was factored with (-1: none)
        self.refreshes = 0  # factorizations so far
        self.iterations: list[int] = []  # PCG iterations of each incremental estimate
        if nodes is not None:
            self._append_nodes(self._new_labels(nodes))
        if problem is not None:
            self._start_from(problem)

    # ------------------------------------------------------------------ reading
    @property
    def nodes(self) -> tuple[Hashable, ...]:
        """The node labels, in index order (the order of every estimate's ``x``)."""
        return tuple(self._labels)

    @property
    def n(self) -> int:
        return len(self._labels)

    @property
    def n_measurements(self) -> int:
        return self._m

    def problem(self) -> Problem:
        """The batch :class:`Problem` of every measurement received so far."""
        if self._problem is None:
            if self._m == 0:
                raise InvalidProblem("the stream has no measurements yet; add some first")
            m = self._m
            self._problem = Problem.from_arrays(
                self._src[:m],
                self._dst[:m],
                self._values[:m],
                self._weights[:m],
                nodes=list(self._labels),
                origin={"source": "stream", "measurements": m},
            )
        return self._problem

    # ------------------------------------------------------------------ adding
    def add(
        self,
        src: Hashable | Sequence[Hashable],
        dst: Hashable | Sequence[Hashable],
        values: float | Sequence[float] | np.ndarray,
        weights: float | Sequence[float] | np.ndarray | None = None,
        *,
        nodes: Iterable[Hashable] | None = None,
    ) -> None:
        """Receive measurements ``values[k]`` of ``x[dst[k]] - x[src[k]]`` (node labels),
        with ``weights`` (inverse variances; default 1). ``nodes``: new labels joining with
        them; a measurement may name only known nodes and these. A measurement on a pair
        already measured adds its weight to the normal equations. Bad input (an unknown
        label, a NaN or infinite value, a weight that is not a positive finite number, a
        node paired with itself) raises :class:`~relest_opt.core.errors.InvalidProblem` and
        leaves the stream as it was. The estimate is computed when asked for
        (:meth:`estimate`)."""
        scalar = np.ndim(values) == 0
        src_list = [src] if scalar else list(src)  # type: ignore[arg-type]
        dst_list = [dst] if scalar else list(dst)  # type: ignore[arg-type]
        y = np.atleast_1d(np.asarray(values, dtype=float))
        if y.ndim != 1 or not (len(src_list) == len(dst_list) == y.size):
            raise InvalidProblem(
                f"src, dst and values must be equally long lists of scalars (got "
                f"{len(src_list)}, {len(dst_list)} and values of shape {y.shape})"
            )
        w = (
            np.ones(y.size)
            if weights is None
            else np.broadcast_to(np.asarray(weights, dtype=float), y.shape).copy()
        )
        bad = np.flatnonzero(~np.isfinite(y))
        if bad.size:
            raise InvalidProblem(f"measurement {bad[0]} of this add is {y[bad[0]]}; not a number")
        bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
        if bad.size:
            raise InvalidProblem(
                f"weight {bad[0]} of this add is {w[bad[0]]}; weights are inverse variances "
                "and must be positive finite numbers"
            )
        joining = self._new_labels(nodes) if nodes is not None else []
        where = self._where
        offset = {label: self.n + k for k, label in enumerate(joining)}

        def index(label: Hashable) -> int:
            found = where.get(label, offset.get(label))
            if found is None:
                raise InvalidProblem(
                    f"measurement names node {label!r}, which the stream does not have; pass "
                    "it in nodes= to add it"
                )
            return found

        s = np.array([index(label) for label in src_list], dtype=np.int64)
        d = np.array([index(label) for label in dst_list], dtype=np.int64)
        loops = np.flatnonzero(s == d)
        if loops.size:
            raise InvalidProblem(
                f"measurement {loops[0]} of this add pairs node {src_list[loops[0]]!r} with "
                "itself; measure neighbours only"
            )
        # checked: from here on nothing raises
        self._append_nodes(joining)
        self._append(s, d, y, w)

    def _new_labels(self, nodes: Iterable[Hashable]) -> list[Hashable]:
        labels = list(nodes)
        known = [label for label in labels if label in self._where]
        if known or len(set(labels)) != len(labels):
            twice = known[0] if known else next(x for x in labels if labels.count(x) > 1)
            raise InvalidProblem(f"node {twice!r} is in the stream already or given twice")
        return labels

    def _append_nodes(self, labels: list[Hashable]) -> None:
        start = self.n
        self._labels.extend(labels)
        self._where.update({label: start + k for k, label in enumerate(labels)})
        if labels:
            self._problem = self._solution = None

    def _append(self, s: np.ndarray, d: np.ndarray, y: np.ndarray, w: np.ndarray) -> None:
        need = self._m + y.size
        if need > self._src.size:  # amortised doubling: no copy per add
            size = max(need, 2 * self._src.size)
            for name in ("_src", "_dst", "_values", "_weights"):
                old = getattr(self, name)
                grown = np.empty(size, dtype=old.dtype)
                grown[: self._m] = old[: self._m]
                setattr(self, name, grown)
        part = slice(self._m, need)
        self._src[part], self._dst[part], self._values[part], self._weights[part] = s, d, y, w
        self._m = need
        if y.size:
            self._problem = self._solution = None

    def _start_from(self, problem: Problem) -> None:
        if not isinstance(problem, Problem):
            raise InvalidProblem(f"expected a relest_opt.Problem, got {type(problem).__name__}")
        if problem.dim > 1 or problem.anchored:
            raise InvalidProblem("a stream takes scalar, unanchored problems (for now)")
        self._append_nodes(self._new_labels(problem.nodes))
        self._append(problem.src, problem.dst, problem.values, problem.weights)

    # ------------------------------------------------------------------ estimating
    def estimate(self) -> Solution:
        """The least-squares estimate of every measurement so far (minimum-norm gauge),
        judged by the core as a batch run is (status, residual, error bound). Raises
        :class:`~relest_opt.core.errors.InvalidProblem` while the measured graph is not
        connected."""
        if self._solution is not None:
            return self._solution
        problem = self.problem()
        if self.solver != INCREMENTAL:
            from relest_opt.core.solve import solve

            self._solution = solve(problem, self.solver, **self.options)
            return self._solution
        from relest_opt.core.solve import judge

        start = time.perf_counter()
        x, count, done, preconditioner = self._pcg(problem)
        elapsed = time.perf_counter() - start
        outcome = Outcome(
            x=x,
            claimed_converged=done,
            backend_status="converged" if done else "max_iter",
            iterations=count,
            info={"refreshes": self.refreshes},
            preconditioner=preconditioner,
        )
        solution = judge(problem, _Incremental(), {"tol": self.tol}, outcome, 0.0, elapsed)
        self._x = x
        self.iterations.append(count)
        self._solution = solution
        return solution

    def _refresh(self, problem: Problem) -> None:
        """Factor the current ``L`` (grounded at the first factor's node)."""
        L = problem.normal.L
        ground = None if self._factor is None else np.array([self._factor.ground])
        self._factor = GroundedFactorization(L, ground)
        self._factor_n, self._factor_m = problem.n, self._m
        self.refreshes += 1

    def _pcg(self, problem: Problem) -> tuple[np.ndarray, int, bool, Any]:
        """PCG on the grounded ``L_FF x_F = x~_F / 2`` from the last estimate (module text);
        refactors once when the old factor needs more than ``refresh_after`` iterations."""
        n = problem.n
        x = np.zeros(n)
        if self._x is not None:
            x[: self._x.size] = self._x
            x[self._x.size :] = self._x.mean()
        if self._factor is None:
            self._refresh(problem)
        total = 0
        for attempt in (0, 1):
            fresh = self._factor_m == self._m
            budget = MAX_ITER if fresh or attempt else self.refresh_after
            x, count, done = self._iterate(problem, x, budget)
            total += count
            if done or fresh:
                break
            self._refresh(problem)
        return x - x.mean(), total, done, self._centred_preconditioner(problem)

    def _preconditioner(self, problem: Problem) -> Any:
        factor, k = self._factor, self._factor_n
        assert factor is not None
        degrees = problem.normal.L.diagonal()[k:]
        ground = factor.ground

        def apply(r: np.ndarray) -> np.ndarray:
            z = np.empty_like(r)
            z[:k] = factor.solve_grounded(r[:k])
            z[k:] = r[k:] / degrees
            z[ground] = 0.0
            return z

        return apply

    def _centred_preconditioner(self, problem: Problem) -> Any:
        apply = self._preconditioner(problem)

        def centred(v: np.ndarray) -> np.ndarray:
            z = apply(v - v.mean())
            return z - z.mean()

        return centred

    def _iterate(
        self, problem: Problem, x: np.ndarray, budget: int
    ) -> tuple[np.ndarray, int, bool]:
        """PCG with node ``ground`` held fixed, until the full residual ``||2 L x - x~||``
        (the ground's row is minus the sum of the others, ``1^T x~ = 0``) is within
        ``MARGIN * tol`` of ``||x~||``, or ``budget`` iterations."""
        assert self._factor is not None
        L, xt = problem.normal.L, problem.normal.xt
        ground = self._factor.ground
        apply = self._preconditioner(problem)
        goal = MARGIN * self.tol * max(safe_norm(xt), 1e-300) / 2.0  # on L x - x~/2
        x = x.copy()
        r = 0.5 * xt - L @ x
        r[ground] = 0.0

        def full(r: np.ndarray) -> float:
            return float(np.hypot(safe_norm(r), r.sum()))

        if full(r) <= goal:
            return x, 0, True
        z = apply(r)
        p = z.copy()
        rz = float(r @ z)
        for k in range(1, budget + 1):
            q = L @ p
            q[ground] = 0.0
            alpha = rz / float(p @ q)
            x += alpha * p
            r -= alpha * q
            if full(r) <= goal:
                return x, k, True
            z = apply(r)
            rz, before = float(r @ z), rz
            p = z + (rz / before) * p
        return x, budget, False

    # ------------------------------------------------------------------ uncertainty
    def uncertainty(self, nodes: Iterable[Hashable] | None = None) -> dict[Hashable, float]:
        """``{label: error variance}`` of the current estimate for ``nodes`` (default: all),
        equal to ``ro.uncertainty(stream.problem(), method="exact")`` (minimum-norm gauge):
        ``Sigma_ii = G_ii - 2 (G 1)_i / n + 1^T G 1 / n^2`` with ``G`` the grounded inverse
        of ``2 L``, from the current factor (refreshed first if measurements arrived since)
        with one solve per node asked and one for ``G 1``."""
        problem = self.problem()
        labels = list(self._labels if nodes is None else nodes)
        unknown = [label for label in labels if label not in self._where]
        if unknown:
            raise InvalidProblem(f"node {unknown[0]!r} is not in the stream")
        if self._factor is None or self._factor_m != self._m or self._factor_n != problem.n:
            self._refresh(problem)
        factor = self._factor
        assert factor is not None
        n = problem.n
        index = np.array([self._where[label] for label in labels], dtype=np.int64)
        g1 = 0.5 * factor.solve_grounded(np.ones(n))  # G = (2 L)^-1 grounded = L^-1 / 2
        diagonal = np.empty(index.size)
        for start in range(0, index.size, BLOCK):  # BLOCK columns of G at a time
            part = index[start : start + BLOCK]
            columns = np.zeros((n, part.size))
            columns[part, np.arange(part.size)] = 1.0
            solved = 0.5 * factor.solve_grounded(columns)
            diagonal[start : start + part.size] = solved[part, np.arange(part.size)]
        variance = diagonal - 2.0 * g1[index] / n + g1.sum() / n**2
        return dict(zip(labels, variance.tolist(), strict=True))

    def __repr__(self) -> str:
        return f"Stream(n={self.n}, m={self._m}, solver={self.solver!r})"
