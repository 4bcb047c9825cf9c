"""The relative-measurement problem, expressed once.

Agent ``i`` holds, for a neighbour ``j``, a measurement ``x~_ij`` of ``x_j - x_i``. Stacking the
measured ordered pairs ``k = (i, j)`` (an edge may be measured in one direction or both), with
optional weights ``w_k`` (inverse variances), the weighted least-squares cost is

    phi(x) = 1/2 sum_k w_k (x_i - x_j + x~_ij)^2 = 1/2 || W^1/2 (C x + y) ||^2,

where row ``k`` of ``C`` is ``e_i - e_j`` and ``y_k = x~_ij``. With unit weights and both
directions measured this is the paper's eq. (1). Every other view is derived from the same
stacked pairs, lazily and once:

- least squares ``(C, y)`` with the weights folded in (rows scaled by ``sqrt(w)``);
- quadratic program ``P = C^T W C``, ``q = C^T W y``, ``const = 1/2 y^T W y``;
- normal equations ``2 L x = x~`` (eq. 4) with ``L = P / 2`` and ``x~ = -q``;
- distributed ``F0 = D^-1 A``, ``u0 = 1/2 D^-1 x~`` (eqs. 7-9), ``D = diag(L)``, ``A = D - L``.

``L`` is the Laplacian of the graph whose edge ``{i, j}`` weighs ``(w_ij + w_ji) / 2`` (a
direction that is not measured contributes 0), so the paper's formulas are the special case
of unit weights with both directions measured: ``L`` is then the plain graph Laplacian and
``x~_i = sum_j (x~_ji - x~_ij)`` as printed below eq. (4).
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import scipy.sparse as sp

from relest_opt.core import blocks
from relest_opt.core.derived import DerivedCache
from relest_opt.core.errors import InvalidProblem, PrecisionWarning
from relest_opt.core.files import parse
from relest_opt.core.graph import GraphIndex, is_bipartite, laplacian, symmetric_adjacency
from relest_opt.core.linalg import PRECISION_SPREAD, SAFE_HIGH, SAFE_LOW, safe_norm
from relest_opt.core.noise import Gaussian, Noiseless, NoiseModel, Uniform, parse_noise


@dataclass(frozen=True)
class LeastSquares:
    """``min 1/2 ||C x + y||^2`` with the weights folded into ``C`` and ``y``."""

    C: sp.csr_array
    y: np.ndarray


@dataclass(frozen=True)
class Quadratic:
    """``min 1/2 x^T P x + q^T x + const``; ``P`` is symmetric (both triangles stored)."""

    P: sp.csc_array
    q: np.ndarray
    const: float

    @cached_property
    def P_upper(self) -> sp.csc_array:
        """Upper triangle of ``P`` in CSC form, as OSQP and Clarabel expect."""
        return sp.csc_array(sp.triu(self.P, format="csc"))

    @cached_property
    def gauge_row(self) -> sp.csc_array:
        """``1^T`` as a 1 x n CSC matrix: ``1^T x = 0`` picks the minimum-norm optimum."""
        n = self.q.size
        return sp.csc_array((np.ones(n), np.arange(n), np.array([0, n])), shape=(n, 1)).T.tocsc()


@dataclass(frozen=True)
class NormalEquations:
    """``2 L x = x~`` (eq. 4)."""

    L: sp.csr_array
    xt: np.ndarray


@dataclass(frozen=True)
class Distributed:
    """Sigma_0's ``x(t+1) = F0 x(t) + u0`` (eqs. 7-9) and its memory variant (eq. 10).

    On coupled vector states (``docs/design.md``, "Coupled vector states") the same
    equations on the flat ``x.reshape(-1)`` with the blocks of ``L_b = D_b - A_b``:
    ``F0 = D_b^-1 A_b``, ``u0 = 1/2 D_b^-1 x~``; ``block_degrees`` holds ``D_b``, ``(n, d,
    d)`` (None for scalar states, whose ``degrees`` are the diagonal of ``L``)."""

    F0: sp.csr_array
    u0: np.ndarray
    degrees: np.ndarray
    xt: np.ndarray
    const: float
    residual_scale: float
    block_degrees: np.ndarray | None = None

    def system(self, eta: float) -> tuple[sp.csr_array, np.ndarray]:
        """``(F_eta, u_eta) = (eta I + (1 - eta) F0, (1 - eta) u0)``, eq. (10)."""
        if eta == 0.0:  # Sigma_0 itself: no diagonal to store (it would be explicit zeros)
            return self.F0, self.u0
        n = self.degrees.size
        F = sp.csr_array(eta * sp.eye_array(n, format="csr") + (1.0 - eta) * self.F0)
        F.sort_indices()
        return F, (1.0 - eta) * self.u0

    def _times_degrees(self, v: np.ndarray) -> np.ndarray:
        """``D v``, or ``D_b v`` block by block on coupled states (flat ``v``)."""
        if self.block_degrees is None:
            return v * self.degrees
        return blocks.apply_diagonal(self.block_degrees, v)

    def gradient_from_step(self, step: np.ndarray, eta: float) -> np.ndarray:
        """The gradient ``2 L x - x~`` at ``x`` from one step ``x(t+1) - x(t)`` of eq. (10).

        Since ``F0 x + u0 - x = -1/2 D^-1 (2 L x - x~)``, the step of Sigma_eta is
        ``-(1 - eta)/2 D^-1 grad``: the residual of every iterate comes free with the step
        (``D_b`` on coupled states).
        """
        if self.block_degrees is None:
            return step * (-2.0 / (1.0 - eta)) * self.degrees
        return self._times_degrees(step) * (-2.0 / (1.0 - eta))

    def check_from_step(
        self, x: np.ndarray, x_next: np.ndarray, eta: float, work: np.ndarray
    ) -> tuple[float, float]:
        """Relative residual and cost ``phi`` of ``x`` from one step ``x_next`` of eq. (10),
        in place in ``work`` (no allocation: at 10^6 nodes fresh arrays cost page faults;
        coupled states allocate one block product).

        Same formulas as :meth:`gradient_from_step` and ``Problem.cost``:
        ``grad = -s D (x_next - x)`` with ``s = 2 / (1 - eta)``, and
        ``phi = 1/2 x^T grad - 1/2 x^T x~ + const``.
        """
        np.subtract(x_next, x, out=work)
        if self.block_degrees is None:
            work *= self.degrees
        else:
            work[:] = blocks.apply_diagonal(self.block_degrees, work)
        scale = 2.0 / (1.0 - eta)
        residual = scale * safe_norm(work) / self.residual_scale
        cost = 0.5 * (-scale * float(x @ work) - float(x @ self.xt)) + self.const
        return residual, cost

    def limit(self, x_star: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Where Sigma_0 and Sigma_eta go from ``x0`` (zeros by default; ``docs/design.md``,
        "The gauge").

        ``pi = D 1`` is a left eigenvector of ``F0`` with ``pi^T u0 = 0``, so the
        degree-weighted sum ``d^T x(t)`` never changes and the limit is the optimum with that
        sum: ``x* + (d^T x0 - d^T x*) / (1^T d) 1``. On coupled states the left
        eigenvectors are ``D_b (1 (x) I_d)``: ``sum_i D_i x_i`` stays put, and the limit is
        ``x*`` plus the translation ``(sum_i D_i)^-1 sum_i D_i (x0_i - x*_i)``, ``(n, d)``.
        """
        if self.block_degrees is not None:
            D = self.block_degrees
            shape = (D.shape[0], D.shape[1])
            gap = -np.asarray(x_star, dtype=float).reshape(shape)
            if x0 is not None:
                gap = gap + np.asarray(x0, dtype=float).reshape(shape)
            shift = np.linalg.solve(D.sum(axis=0), np.einsum("iab,ib->a", D, gap))
            return np.asarray(x_star, dtype=float).reshape(shape) + shift
        start = 0.0 if x0 is None else float(self.degrees @ x0)
        return x_star + (start - float(self.degrees @ x_star)) / float(self.degrees.sum())


class Problem:
    """Noisy relative measurements on a connected undirected graph.

    Build one with :meth:`simulate` or :meth:`from_measurements`. Node labels may be any
    hashable; ``nodes`` gives them in index order, and every vector (``x``, ``true_states``)
    follows that order.

    Examples
    --------
    >>> import relest_opt as ro
    >>> prob = ro.Problem.simulate(ro.topologies.ring(6), seed=0)
    >>> prob.n, prob.n_measurements
    (6, 12)
    """

    def __init__(
        self,
        index: GraphIndex,
        src: np.ndarray,
        dst: np.ndarray,
        values: np.ndarray,
        weights: np.ndarray,
        *,
        graph: nx.Graph | None = None,
        true_states: np.ndarray | None = None,
        origin: Mapping[str, Any] | None = None,
        adjacency: sp.csr_array | None = None,
        anchors: Mapping[int, float] | None = None,
    ) -> None:
        self._index = index
        self.graph = graph
        self.src = _frozen(src.astype(np.int64))  # copies: the caller's arrays stay theirs
        self.dst = _frozen(dst.astype(np.int64))
        self.values = _frozen(values.astype(float))
        weights = np.asarray(weights, dtype=float)
        self._information: np.ndarray | None = None  # (m, d, d) when coupled
        self._highest: np.ndarray | None = None  # largest eigenvalue of each information
        if weights.ndim == 3:  # one d x d information per measurement (core/blocks.py)
            if self.values.ndim != 2 or self.values.shape[1] != weights.shape[-1]:
                raise InvalidProblem(
                    f"information matrices of shape {weights.shape[1:]} need vector values "
                    f"of {weights.shape[-1]} coordinates, but values have shape "
                    f"{self.values.shape}"
                )
            weights, information, highest = blocks.split_information(weights, *self.values.shape)
            if information is not None:
                self._information = _frozen(information)
                self._highest = _frozen(highest)
        self.weights = _frozen(weights.astype(float))
        self.true_states = None if true_states is None else _frozen(true_states)
        self.origin: dict[str, Any] = dict(origin or {})
        self._cache = DerivedCache()  # what derived() computed (core/derived.py)
        self._check_representable()
        self._warn_precision()
        self.anchor_index, self.anchor_values = _anchor_arrays(index, anchors)
        self.outlier_mask: np.ndarray | None = None  # simulated gross errors (simulate)
        if self.anchored and self.anchor_values.shape[1:] != self.values.shape[1:]:
            raise InvalidProblem(
                f"anchor values have {self.anchor_values.shape[1:] or 'no'} coordinates but the "
                f"measurements have {self.values.shape[1:] or 'none'}; give one value per "
                "anchor for scalar states, one vector of d numbers for vector states"
            )
        if adjacency is not None:  # assembled already by the caller, from these pairs
            self.__dict__["adjacency"] = adjacency

    # ------------------------------------------------------------------ construction
    @classmethod
    def simulate(
        cls,
        graph: nx.Graph | GraphIndex,
        seed: int | None = 0,
        noise: str | NoiseModel = "uniform",
        states: np.ndarray | Mapping[Hashable, float] | None = None,
        anchors: Sequence[Hashable] | Mapping[Hashable, float] | None = None,
        dim: int = 1,
        outliers: float = 0.0,
        outlier_scale: float = 10.0,
    ) -> Problem:
        """Draw true states and two independent noisy measurements per edge.

        Parameters
        ----------
        graph
            A connected undirected networkx graph, or a :class:`GraphIndex` (e.g. from
            :func:`relest_opt.graphs.index_from_spec`, which skips networkx for large graphs).
        seed
            Seed of the ``numpy.random.default_rng`` used for the states and the noise.
        noise
            A noise model or spec (see :func:`relest_opt.core.noise.parse_noise`); default
            ``"uniform"``: U(-0.1, 0.1), the paper's additive uniform noise.
        states
            True states (an array in node order or a mapping label -> value); default: drawn
            from U(-1, 1).
        anchors
            Nodes whose states are known: labels (known at their true states) or a mapping
            label -> known value (see :attr:`anchors`).
        dim
            1 (scalar states) or 2, 3: vector states (relative positions), every coordinate
            drawn and measured independently with the same noise model.
        outliers, outlier_scale
            The fraction of measurements that are gross errors: chosen uniformly without
            replacement, their noise replaced by U(-outlier_scale, outlier_scale) (default
            10, against states in U(-1, 1)); drawn from a generator of its own (seeded by
            ``[seed, 1]``), so the other measurements are those of ``outliers=0``.
            :attr:`outlier_mask` says which they are.

        Each edge ``{i, j}`` gets ``x~_ij = x_j - x_i + e_ij`` and ``x~_ji = x_i - x_j + e_ji``
        with independent noise draws, and unit weights; on a weighted graph (a weighted
        family such as ``wgrid``, or a ``"weight"`` on every edge) both take the edge's weight
        ``w`` and their noise draws are divided by ``sqrt(w)`` (weights are inverse
        variances).
        """
        index = graph if isinstance(graph, GraphIndex) else GraphIndex.from_networkx(graph)
        model = parse_noise(noise)
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0
        ):
            raise InvalidProblem(f"seed must be an integer >= 0 or None, got {seed!r}")
        if dim not in (1, 2, 3) or isinstance(dim, bool):
            raise InvalidProblem(f"dim must be 1, 2 or 3, got {dim!r}")
        rng = np.random.default_rng(seed)
        shape = (index.n,) if dim == 1 else (index.n, dim)
        truth = rng.uniform(-1.0, 1.0, shape) if states is None else _states_vector(index, states)
        src = np.concatenate([index.edge_u, index.edge_v])
        dst = np.concatenate([index.edge_v, index.edge_u])
        noise = model.sample(rng, src.size * (truth.size // index.n)).reshape(
            (src.size, *truth.shape[1:])
        )
        both = None if index.weights is None else np.concatenate([index.weights, index.weights])
        weights, values = _measured(truth, src, dst, noise, both)
        origin = {"source": "simulate", "seed": seed, "noise": repr(model)}
        mask = _outliers(outliers, outlier_scale, seed, values, truth[dst] - truth[src])
        if mask is not None:
            origin.update(outliers=int(mask.sum()), outlier_scale=float(outlier_scale))
        if anchors is not None and not isinstance(anchors, Mapping):
            anchors = {label: truth[_label_index(index, label)] for label in anchors}
        problem = cls(
            index,
            src,
            dst,
            values,
            weights,
            graph=None if isinstance(graph, GraphIndex) else graph,
            true_states=truth,
            origin=origin,
            anchors=_anchor_map(index, anchors),
        )
        problem.outlier_mask = None if mask is None else _frozen(mask)
        return problem

    @classmethod
    def from_measurements(
        cls,
        graph: nx.Graph,
        measurements: Mapping[tuple[Hashable, Hashable], float],
        weights: Mapping[tuple[Hashable, Hashable], float] | None = None,
        *,
        anchors: Mapping[Hashable, float] | None = None,
    ) -> Problem:
        """A problem from a user's data: ``{(i, j): measured x_j - x_i}``.

        Every edge must be measured in at least one direction; both directions may be given.
        ``weights`` (optional, same keys) are positive inverse variances; default 1.
        ``anchors`` ``{label: value}``: nodes whose states are known (:attr:`anchors`).
        """
        index = GraphIndex.from_networkx(graph)
        if not isinstance(measurements, Mapping):
            raise InvalidProblem(
                "measurements must be a mapping {(i, j): value} of measured x_j - x_i, got "
                f"{type(measurements).__name__}"
            )
        if not measurements:
            raise InvalidProblem("no measurements given; pass {(i, j): value} for each edge")
        keys = list(measurements)
        src, dst = _pair_indices(index, keys)
        values = _finite_values("measurement", keys, [measurements[k] for k in keys], True)
        w = np.ones(len(keys)) if weights is None else _weights_for(keys, weights)
        _check_pairs_cover_edges(index, src, dst)
        origin = {"source": "measurements", "weighted": weights is not None}
        known = _anchor_map(index, anchors)
        return cls(index, src, dst, values, w, graph=graph, origin=origin, anchors=known)

    @classmethod
    def from_arrays(
        cls,
        src: Any,
        dst: Any,
        values: Any,
        weights: Any = None,
        *,
        n: int | None = None,
        nodes: Sequence[Hashable] | None = None,
        origin: Mapping[str, Any] | None = None,
        anchors: Mapping[Hashable, float] | None = None,
    ) -> Problem:
        """A problem from index arrays: node ``src[k]`` measured ``x_dst[k] - x_src[k]`` as
        ``values[k]``, with weight ``weights[k]`` (inverse variance; default 1).

        ``values`` is ``(m,)`` (scalar states) or ``(m, d)``, ``d = 2, 3`` (vector states).
        With vector values ``weights`` is ``(m,)`` (one inverse variance per measurement,
        shared by its coordinates, which then decouple) or ``(m, d, d)``: a symmetric
        positive definite information matrix ``Omega_k`` per measurement (the inverse of its
        noise covariance), which couples the coordinates (:attr:`coupled`; the cost is
        ``1/2 sum_k r_k^T Omega_k r_k``, ``r_k = x_dst - x_src - y_k``;
        :mod:`relest_opt.core.blocks`). Informations that are all exactly ``w_k I`` are
        taken as the weights ``w_k``.

        The graph is the set of measured pairs (each undirected edge once), so every edge is
        measured by construction; a pair may be measured in one direction, both, or several
        times. Nodes are ``0..n-1`` (``n`` defaults to the largest index + 1), labelled
        ``nodes`` when given. Everything is numpy: 10^6 measurements build in a fraction of
        a second.

        >>> import relest_opt as ro
        >>> ro.Problem.from_arrays([0, 1, 2], [1, 2, 0], [1.0, 1.0, -2.0]).m
        3
        """
        src = _index_array("src", src)
        dst = _index_array("dst", dst)
        if src.shape != dst.shape:
            raise InvalidProblem(f"src and dst differ in length ({src.size} vs {dst.size})")
        if not src.size:
            raise InvalidProblem("no measurements given; src, dst and values are empty")
        values = _value_array(values, src.size)
        matrices = weights is not None and np.ndim(weights) == 3
        if matrices:  # informations: checked and split by the constructor (core/blocks.py)
            given = np.asarray(weights, dtype=float)
            w = np.ones(src.size)  # the graph's pattern only; its weights come after the split
        else:
            w = (
                np.ones(src.size)
                if weights is None
                else _finite_array("weights", weights, src.size)
            )
            bad = np.flatnonzero(w <= 0)
            if bad.size:
                raise InvalidProblem(
                    f"weights[{bad[0]}] is {w[bad[0]]}; weights are inverse variances and must "
                    "be > 0"
                )
            given = w
        n = (
            (int(max(src.max(), dst.max())) + 1 if nodes is None else len(nodes))
            if n is None
            else n
        )
        if min(src.min(), dst.min()) < 0 or max(src.max(), dst.max()) >= n:
            raise InvalidProblem(f"src and dst must be node indices in 0..{n - 1}")
        loops = np.flatnonzero(src == dst)
        if loops.size:
            raise InvalidProblem(
                f"measurement {loops[0]} pairs node {src[loops[0]]} with itself "
                f"({loops.size} such); measure neighbours only"
            )
        index, adjacency = GraphIndex.from_pairs(n, src, dst, 0.5 * w, nodes)
        origin = {"source": "arrays", **(origin or {})}
        known = _anchor_map(index, anchors)
        return cls(
            index,
            src,
            dst,
            values,
            given,
            origin=origin,
            adjacency=None if matrices else adjacency,
            anchors=known,
        )

    @classmethod
    def read(
        cls,
        path: str | Path,
        *,
        anchors: Mapping[Hashable, float] | None = None,
        **options: Any,
    ) -> Problem:
        """A problem from a measurement file: CSV (``i,j,value[,weight]``) or a 2-D pose
        graph in g2o or TORO format; see :mod:`relest_opt.core.files` for ``format``,
        ``coordinate`` and ``frame`` (:func:`~relest_opt.core.files.parse` reads the file
        into arrays, assembled here). ``anchors``: ``{label: value}`` of known nodes, by the
        file's labels (as ``--anchor`` on the command line)."""
        found = parse(path, **options)
        return cls.from_arrays(
            found.src,
            found.dst,
            found.values,
            found.weights,
            nodes=found.nodes,
            origin=found.origin,
            anchors=anchors,
        )

    def _check_representable(self) -> None:
        """Refuse data whose cost float64 cannot hold: the residual check squares values and
        weights, so beyond 1e+-150 it would read 0 or inf and a wrong answer could pass."""
        for what, array, low, high in (
            ("weight", self.weights, SAFE_LOW, SAFE_HIGH),
            (
                "|value|",
                np.abs(self.values)
                if self.values.ndim == 1
                else np.abs(self.values).reshape(self.values.shape[0], -1).max(axis=1),
                0.0,
                SAFE_HIGH,
            ),
        ):
            bad = np.flatnonzero((array > high) | ((array < low) & (array != 0.0)))
            if bad.size:
                k = int(bad[0])
                raise InvalidProblem(
                    f"{what} {array[k]:.3g} of measurement ({self.nodes[self.src[k]]!r}, "
                    f"{self.nodes[self.dst[k]]!r}) is outside [{low:g}, {high:g}] "
                    f"({bad.size} such): float64 cannot square it; rescale the data (change "
                    "units, or multiply every weight by one constant, which leaves the "
                    "estimate unchanged)"
                )
        with np.errstate(over="ignore"):
            heaviest = self.weights if self._highest is None else self._highest
            cost = heaviest * (self.values**2).reshape(self.values.shape[0], -1).sum(axis=1)
        bad = np.flatnonzero(~(cost <= SAFE_HIGH**2))
        if bad.size:
            k = int(bad[0])
            raise InvalidProblem(
                f"weight x value^2 of measurement ({self.nodes[self.src[k]]!r}, "
                f"{self.nodes[self.dst[k]]!r}) exceeds {SAFE_HIGH**2:g}: float64 cannot hold "
                "the cost; rescale the data"
            )

    def _warn_precision(self) -> None:
        """Warn where the weights spread over ``1 / eps`` or more: the lightest then vanish in
        float64 sums with the heaviest, and the core will say so rather than ``converged``
        (:mod:`relest_opt.core.certify`)."""
        positive = self.weights[self.weights > 0]
        if positive.size == 0:
            return
        low, high = float(positive.min()), float(positive.max())
        if self._highest is not None:  # coupled: the informations' eigenvalues
            high = float(self._highest.max())
        if high >= PRECISION_SPREAD * low:
            warnings.warn(
                f"weights spread from {low:.1e} to {high:.1e} (x{high / low:.1e}), beyond the "
                f"{PRECISION_SPREAD:.1e} float64 resolves: the estimate may not be certifiable; "
                "merge or drop the weakest measurements, or solve the strongly measured "
                "parts separately",
                PrecisionWarning,
                stacklevel=_outside_the_package(),
            )

    # ------------------------------------------------------------------ basic facts
    @property
    def nodes(self) -> tuple[Hashable, ...]:
        return self._index.nodes

    @property
    def n(self) -> int:
        """Number of agents."""
        return self._index.n

    @property
    def m(self) -> int:
        """Number of undirected edges."""
        return self._index.m

    @property
    def n_measurements(self) -> int:
        """Number of measured ordered pairs (``2 m`` when both directions are measured)."""
        return int(self.src.size)

    @property
    def structure(self) -> GraphIndex:
        """The unweighted graph as index arrays (labels, edges, adjacency)."""
        return self._index

    @cached_property
    def is_bipartite(self) -> bool:
        return is_bipartite(self._index.adjacency)

    @cached_property
    def edge_of_measurement(self) -> np.ndarray:
        """For each measured pair ``k``, the index of its undirected edge in ``structure``."""
        codes = _edge_codes(self.n, self.src, self.dst)
        edges = _edge_codes(self.n, self._index.edge_u, self._index.edge_v)
        order = np.argsort(edges)
        return _frozen(order[np.searchsorted(edges[order], codes)])

    def derived(
        self, key: Hashable, compute: Callable[[], Any], *, keep: bool = False, graph: bool = False
    ) -> Any:
        """A quantity derived from the problem (e.g. a spectral summary), computed by
        ``compute`` on first use and kept: a Problem never changes. ``key``: the core's are
        typed (``spectral.SummaryKey``, ``certify.CheckKey``; :mod:`relest_opt.core.derived`),
        a solver's any hashable. ``keep=True`` survives :meth:`forget_derived` (the core's own
        checks, which are never timed). ``graph=True`` marks a quantity of the weighted graph
        alone (``L``, its spectrum, its hop distances), not of the measured values: a vector
        problem's coordinates (:meth:`coordinate`) share it, so it is computed once for all of
        them."""
        return self._cache.get(key, compute, keep=keep, graph=graph)

    def known(self, *matches: Any) -> Any | None:
        """The first quantity :meth:`derived` holds now whose key one of ``matches`` accepts:
        a key type (``known(SummaryKey)``: any spectral summary), a key, or a predicate
        ``match(key) -> bool``."""
        return self._cache.known(*matches)

    def forget_derived(self) -> None:
        """Drop what :meth:`derived` kept (benchmarks time each design of parameters anew),
        except the core's own checks (``keep=True``)."""
        self._cache.forget()

    # ------------------------------------------------------------------ vector states
    @property
    def dim(self) -> int:
        """1 for scalar states; d (2 or 3) for vector states (relative positions)."""
        return 1 if self.values.ndim == 1 else int(self.values.shape[1])

    @property
    def coupled(self) -> bool:
        """Whether the coordinates of vector states are coupled: a ``d x d`` information per
        measurement that is not a multiple of ``I`` (:attr:`information`). The normal
        equations are then one block system ``2 L_b x = x~`` on the flat ``x.reshape(-1)``
        (:mod:`relest_opt.core.blocks`), solved by the solvers that declare
        ``accepts_coupled``; otherwise the coordinates decouple (:meth:`coordinate`)."""
        return self._information is not None

    @cached_property
    def information(self) -> np.ndarray:
        """The ``(m, d, d)`` information matrix of every measurement (``d = 1`` for scalar
        states): the given ``Omega_k`` of a coupled problem (symmetrised), else ``w_k I``.
        On a coupled problem :attr:`weights` holds ``lambda_min(Omega_k)``, the isotropic
        lower bound ``Omega_k >= w_k I`` that the scalar views of the graph (``adjacency``,
        the certificate's spanning tree, the weight spread) use."""
        if self._information is not None:
            return self._information
        return _frozen(self.weights[:, None, None] * np.eye(self.dim))

    @cached_property
    def surrogate(self) -> Problem:
        """The scalar problem on the same pairs with weights ``tr(Omega_k) / d`` and values 0
        (no anchors): its Laplacian ``L_s`` brackets a coupled problem's block Laplacian,
        ``c_lo L_s (x) I <= L_b <= c_hi L_s (x) I`` with ``c_lo, c_hi`` the extreme ratios of
        ``Omega_k``'s eigenvalues to ``tr(Omega_k) / d``, so a preconditioner of ``L_s``
        applied to each coordinate preconditions ``L_b`` (``kit.LaplacianIteration``;
        the graph probe of ``auto``)."""
        info = self.information
        weights = np.trace(info, axis1=1, axis2=2) / info.shape[1]
        return self._replace(values=np.zeros(self.n_measurements), weights=weights, anchors=None)

    def coordinate(self, k: int) -> Problem:
        """The scalar problem of coordinate ``k`` of a vector problem: the same graph,
        weights and Laplacian (with one scalar weight per measurement the coordinates
        decouple: ``2 L X = X~`` column by column), the measurements' ``k``-th entries."""
        if self.coupled:
            raise InvalidProblem(
                "the coordinates of a coupled problem (a d x d information per measurement) "
                "do not decouple: solve it whole (solvers that declare accepts_coupled)"
            )
        if self.dim == 1:
            if k != 0:
                raise InvalidProblem(f"a scalar problem has coordinate 0 only, not {k}")
            return self
        if not 0 <= k < self.dim:
            raise InvalidProblem(f"coordinate {k} is not in 0..{self.dim - 1}")
        truth = None if self.true_states is None else self.true_states[:, k]
        normal = NormalEquations(L=self.normal.L, xt=_frozen(self.normal.xt[:, k]))
        part = self._replace(
            values=self.values[:, k],
            true_states=truth,
            origin={**self.origin, "coordinate_of": self.dim, "coordinate": k},
            anchors=self._anchor_mapping(k),
            shared=True,  # the same L: its spectrum and bounds are computed once
        )
        part.__dict__["normal"] = normal
        return part

    # ------------------------------------------------------------------ anchors
    @property
    def anchored(self) -> bool:
        """Whether some nodes' states are known (then there is no gauge: ``"anchored"``)."""
        return bool(self.anchor_index.size)

    @property
    def anchors(self) -> dict[Hashable, float]:
        """``{label: known value}`` of the anchored nodes (empty when none).

        With anchors ``A`` at values ``a`` the least-squares estimate minimises eq. (1) over
        the free nodes ``F`` only: ``2 L_FF x_F = x~_F - 2 L_FA a`` (the grounded system,
        ``docs/design.md``), ``x_A = a``; connected graphs make ``L_FF`` definite.
        """
        nodes = self.nodes
        return {
            nodes[i]: (float(v) if np.ndim(v) == 0 else tuple(map(float, v)))
            for i, v in zip(self.anchor_index, self.anchor_values, strict=True)
        }

    def with_anchors(self, anchors: Mapping[Hashable, float] | None) -> Problem:
        """The same measurements with these nodes known (``None`` or ``{}``: none)."""
        return self._replace(anchors=_anchor_map(self._index, anchors) if anchors else None)

    def _anchor_mapping(self, k: int | None = None) -> dict[int, Any] | None:
        """``{node index: value}`` of the anchors (coordinate ``k`` of vector values)."""
        if not self.anchored:
            return None
        values = self.anchor_values if k is None else self.anchor_values[:, k]
        return dict(zip(self.anchor_index.tolist(), values, strict=True))

    def _replace(self, *, shared: bool = False, **changes: Any) -> Problem:
        """A problem derived from this one (:meth:`coordinate`, :meth:`with_anchors`,
        :func:`relest_opt.core.robust.reweighted`): every field copied, ``changes`` applied (the
        constructor's arguments by name, and ``outlier_mask``), the constructor's checks run
        again, and a fresh derived cache, or with ``shared`` one that shares this problem's
        quantities of the graph alone (``derived(..., graph=True)``: the same ``L``).
        ``adjacency``, when computed, is carried unless the pairs or the weights change."""
        fields: dict[str, Any] = {
            "index": self._index,
            "src": self.src,
            "dst": self.dst,
            "values": self.values,
            "weights": self.weights if self._information is None else self._information,
            "graph": self.graph,
            "true_states": self.true_states,
            "origin": self.origin,
            "anchors": self._anchor_mapping(),
            "outlier_mask": self.outlier_mask,
        }
        if not changes.keys() & {"index", "src", "dst", "weights"}:
            fields["adjacency"] = self.__dict__.get("adjacency")
        fields.update(changes)
        mask = fields.pop("outlier_mask")
        pairs = [fields.pop(name) for name in ("index", "src", "dst", "values", "weights")]
        problem = type(self)(*pairs, **fields)
        problem.outlier_mask = mask
        if shared:
            problem._cache = self._cache.sharing_graph()
        return problem

    @cached_property
    def free_index(self) -> np.ndarray:
        """The nodes not anchored, in node order."""
        return _frozen(np.setdiff1d(np.arange(self.n), self.anchor_index))

    @cached_property
    def reduced(self) -> NormalEquations:
        """The anchored problem's system on the free nodes: ``L_FF x_F = xt / 2`` with
        ``xt = x~_F - 2 L_FA a`` (``NormalEquations`` of the free nodes; ``L`` definite)."""
        free, anchored = self.free_index, self.anchor_index
        if self.coupled:  # the free nodes' d rows each; x~ and the anchors' values flat
            free = blocks.block_rows(free, self.dim)
            anchored = blocks.block_rows(anchored, self.dim)
            rows = sp.csr_array(self.normal.L)[free]
            known = self.anchor_values.ravel()
            xt = self.normal.xt[free] - 2.0 * (rows[:, anchored] @ known)
            return NormalEquations(L=sp.csr_array(rows[:, free]), xt=_frozen(xt))
        L = sp.csr_array(self.normal.L)
        rows = L[free]
        xt = self.normal.xt[free] - 2.0 * (rows[:, anchored] @ self.anchor_values)
        return NormalEquations(L=sp.csr_array(rows[:, free]), xt=_frozen(xt))

    def complete(self, x_free: np.ndarray) -> np.ndarray:
        """The full state vector from the free nodes' states and the anchors' values (a
        coupled problem's flat free rows give ``(n, d)``)."""
        if self.coupled:
            x_free = np.reshape(x_free, (-1, self.dim))
        x = np.empty((self.n, *np.shape(x_free)[1:]))
        x[self.free_index] = x_free
        x[self.anchor_index] = self.anchor_values
        return x

    def index_of(self, label: Hashable) -> int:
        try:
            return self._index.index[label]
        except KeyError:
            raise InvalidProblem(f"node {label!r} is not in the graph") from None

    def states_by_label(self, x: np.ndarray) -> dict[Hashable, Any]:
        """``{label: x_i}`` for a vector in node order (a list of d numbers per node for
        vector states)."""
        vector = self.check_vector(x)
        return dict(zip(self.nodes, vector.tolist(), strict=True))

    def check_vector(self, x: Any, name: str = "x") -> np.ndarray:
        """``x`` as a finite float vector of length n, or :class:`InvalidProblem`."""
        try:
            vector = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            raise InvalidProblem(f"{name} must be a vector of {self.n} numbers") from None
        expected = (self.n,) if self.dim == 1 else (self.n, self.dim)
        if vector.shape != expected:
            raise InvalidProblem(
                f"{name} has shape {vector.shape}, but the problem has {self.n} nodes"
                + (f" of {self.dim} coordinates" if self.dim > 1 else "")
                + f"; pass shape {expected}, in the order of problem.nodes"
            )
        if not np.all(np.isfinite(vector)):
            raise InvalidProblem(f"{name} contains NaN or infinite entries")
        return vector

    # ------------------------------------------------------------------ views
    @cached_property
    def least_squares(self) -> LeastSquares:
        if self.coupled:  # block row k: U_k (e_src - e_dst), Omega_k = U_k^T U_k; y flat
            U = blocks.whitening(self.information)
            C = blocks.block_incidence(self.n, self.src, self.dst, U)
            return LeastSquares(C=C, y=_frozen(blocks.apply_blocks(U, self.values).ravel()))
        # row k of C is sqrt(w_k) (e_src - e_dst): two entries per row, written straight in CSR
        root_w = np.sqrt(self.weights)
        rows = self.n_measurements
        index = np.int32 if self.n < 2**31 - 1 else np.int64
        indices = np.empty(2 * rows, dtype=index)
        indices[0::2], indices[1::2] = self.src, self.dst
        data = np.empty(2 * rows)
        data[0::2], data[1::2] = root_w, -root_w
        indptr = np.arange(0, 2 * rows + 1, 2, dtype=index)
        C = sp.csr_array((data, indices, indptr), shape=(rows, self.n))
        C.sort_indices()
        return LeastSquares(C=C, y=_frozen(_per_row(root_w, self.values)))

    @cached_property
    def adjacency(self) -> sp.csr_array:
        """Weighted adjacency ``A``: edge ``{i, j}`` weighs ``(w_ij + w_ji) / 2``, so that
        ``L = D - A`` is ``1/2 C^T W C``."""
        return symmetric_adjacency(self.n, self.src, self.dst, 0.5 * self.weights)

    @cached_property
    def const(self) -> float:
        """The cost's constant term ``1/2 y^T W y`` (``1/2 sum_k y_k^T Omega_k y_k``)."""
        if self.coupled:
            return 0.5 * float(
                np.sum(self.values * blocks.apply_blocks(self.information, self.values))
            )
        return 0.5 * float(np.sum(_per_row(self.weights, self.values**2)))

    @cached_property
    def normal(self) -> NormalEquations:
        if self.coupled:  # the block system on the flat x (core/blocks.py)
            info = self.information
            L = blocks.block_laplacian(self.n, self.src, self.dst, info)
            xt = blocks.block_rhs(self.n, self.src, self.dst, info, self.values)
            return NormalEquations(L=L, xt=_frozen(xt))
        # 1/2 C^T W C assembled straight from the pairs: the Laplacian of weights w_k / 2 per
        # ordered pair, summed over the two directions of an edge.
        xt = _signed_sum(self.n, self.src, self.dst, _per_row(self.weights, self.values))
        return NormalEquations(L=laplacian(self.adjacency), xt=_frozen(xt))

    @cached_property
    def quadratic(self) -> Quadratic:
        normal = self.normal
        quadratic = Quadratic(
            P=sp.csc_array(2.0 * normal.L), q=_frozen(-normal.xt), const=self.const
        )
        if self.coupled:  # the gauge: each coordinate sums to 0, (1^T (x) I_d) x = 0
            d, size = self.dim, self.n * self.dim
            rows = np.tile(np.arange(d), self.n)
            gauge = sp.csc_array((np.ones(size), (rows, np.arange(size))), shape=(d, size))
            quadratic.__dict__["gauge_row"] = gauge
        return quadratic

    @cached_property
    def distributed(self) -> Distributed:
        if self.coupled:  # the block form (core/blocks.py): F0 = D_b^-1 A_b, u0 = D_b^-1 x~ / 2
            D, inverse, F0 = blocks.block_distributed(self.normal.L, self.dim)
            return Distributed(
                F0=F0,
                u0=_frozen(0.5 * blocks.apply_diagonal(inverse, self.normal.xt)),
                degrees=_frozen(self.normal.L.diagonal()),
                xt=self.normal.xt,
                const=self.const,
                residual_scale=self.residual_scale,
                block_degrees=_frozen(D),
            )
        degrees = self.normal.L.diagonal()
        F0 = sp.csr_array(sp.diags_array(1.0 / degrees) @ self.adjacency)
        u0 = 0.5 * _per_row(1.0 / degrees, self.normal.xt)
        return Distributed(
            F0=F0,
            u0=_frozen(u0),
            degrees=_frozen(degrees),
            xt=self.normal.xt,
            const=self.const,
            residual_scale=self.residual_scale,
        )

    # ------------------------------------------------------------------ objective
    def gradient(self, x: np.ndarray) -> np.ndarray:
        """``grad phi(x) = 2 L x - x~`` (eq. 2); on a coupled problem ``2 L_b x - x~`` on the
        flat ``x``, returned in ``x``'s shape ``(n, d)``."""
        if self.coupled:
            x = np.asarray(x, dtype=float)
            return (2.0 * (self.normal.L @ x.reshape(-1)) - self.normal.xt).reshape(x.shape)
        return 2.0 * (self.normal.L @ x) - self.normal.xt

    def cost(self, x: np.ndarray, gradient: np.ndarray | None = None) -> float:
        """``phi(x)`` of eq. (1); pass ``gradient`` (at ``x``) to skip the mat-vec.

        Uses ``phi = x^T L x - x~^T x + const = 1/2 x^T (grad - x~) + const``.
        """
        g = self.gradient(x) if gradient is None else gradient
        xt = self.normal.xt.reshape(np.shape(g)) if self.coupled else self.normal.xt
        return 0.5 * float(np.sum(x * (g - xt))) + self.const

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Whitened residuals ``r_k = sqrt(w_k) (x_dst - x_src - y_k)``, so that
        ``phi(x) = sum_k r_k^2 / 2``."""
        x = np.asarray(x, dtype=float)
        if self.coupled:  # U_k r_k: the whitened residual vector, (m, d)
            U = blocks.whitening(self.information)
            return blocks.apply_blocks(U, x[self.dst] - x[self.src] - self.values)
        return _per_row(np.sqrt(self.weights), x[self.dst] - x[self.src] - self.values)

    def cost_gap(self, x: np.ndarray, optimum: np.ndarray) -> np.ndarray | float:
        """``phi(x) - phi(x*)`` computed as ``(x - x*)^T L (x - x*)``, free of cancellation.

        Exact for any optimum ``x*`` (the gradient vanishes there, and ``L 1 = 0`` makes it
        gauge free). ``x`` may be one state or a ``(T, n)`` array of states (one gap each).
        """
        error = np.asarray(x, dtype=float) - optimum
        if self.coupled:
            if error.ndim == 2:
                flat = error.reshape(-1)
                return float(flat @ (self.normal.L @ flat))
            flat = error.reshape(error.shape[0], -1)
            return np.einsum("ti,ti->t", flat, (self.normal.L @ flat.T).T)
        if error.ndim == 1:
            return float(error @ (self.normal.L @ error))
        return np.einsum("ti,ti->t", error, (self.normal.L @ error.T).T)

    def relative_residual(self, x: np.ndarray, gradient: np.ndarray | None = None) -> float:
        """``||2 L x - x~|| / ||x~||`` (absolute ``||2 L x||`` when ``x~ = 0``); on an
        anchored problem, over the free nodes' rows, relative to the reduced right-hand
        side (the anchors' own rows are not equations)."""
        g = self.gradient(x) if gradient is None else gradient
        if self.anchored:
            g = g[self.free_index]
        return safe_norm(np.ravel(g)) / self.residual_scale

    @cached_property
    def residual_scale(self) -> float:
        norm = safe_norm(self.reduced.xt if self.anchored else self.normal.xt)
        return norm if norm > 0 else 1.0

    def __repr__(self) -> str:
        return (
            f"Problem(n={self.n}, edges={self.m}, measurements={self.n_measurements}, "
            + (f"anchors={self.anchor_index.size}, " if self.anchored else "")
            + f"origin={self.origin})"
        )


# ---------------------------------------------------------------------- input checks
def _outliers(
    fraction: Any, scale: Any, seed: int | None, values: np.ndarray, exact: np.ndarray
) -> np.ndarray | None:
    """Replace ``fraction`` of the measurements' noise by U(-scale, scale), in place; the
    mask of the replaced ones (None when fraction is 0)."""
    for name, value, low, high in (
        ("outliers", fraction, 0.0, 1.0),
        ("outlier_scale", scale, 0.0, SAFE_HIGH),
    ):
        if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
            raise InvalidProblem(f"{name} must be a number, got {value!r}")
        if not low <= float(value) <= high or (name == "outlier_scale" and value <= 0):
            raise InvalidProblem(
                f"{name} must be in [{low:g}, {high:g}] (and > 0 for the scale), got {value!r}"
            )
    if fraction == 0:
        return None
    m = values.shape[0]
    rng = np.random.default_rng(None if seed is None else [seed, 1])
    count = round(float(fraction) * m)
    chosen = rng.choice(m, size=count, replace=False)
    mask = np.zeros(m, dtype=bool)
    mask[chosen] = True
    gross = rng.uniform(-float(scale), float(scale), (count, *values.shape[1:]))
    values[chosen] = exact[chosen] + gross  # x_j - x_i plus the gross error, no other noise
    return mask


def _signed_sum(n: int, src: np.ndarray, dst: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """``sum_k flow_k (e_dst - e_src)`` for scalar or ``(m, d)`` flows."""
    if flow.ndim == 1:
        return np.bincount(dst, flow, n) - np.bincount(src, flow, n)
    total = np.zeros((n, flow.shape[1]))
    np.add.at(total, dst, flow)
    np.subtract.at(total, src, flow)
    return total


def _per_row(weights: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``weights[k] * values[k]`` for scalar (``(m,)``) or vector (``(m, d)``) values."""
    return weights * values if values.ndim == 1 else weights[:, None] * values


def _measured(
    truth: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    noise: np.ndarray,
    weights: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Weights and values of simulated pairs from their noise draws and their edges' weights
    (None: unweighted): ``Problem.simulate``'s arithmetic, entry by entry, for all pairs or
    for a block of them (:func:`simulated_pairs`)."""
    if weights is None:
        weights = np.ones(src.size)
    else:  # a weighted graph: inverse variances per edge, noise divided by sqrt(w)
        noise = _per_row(1.0 / np.sqrt(weights), noise)
    return weights, truth[dst] - truth[src] + noise


SIMULATION_CHUNK = 1 << 20  # pairs drawn at a time by simulated_pairs


def simulated_pairs(
    index: GraphIndex,
    seed: int | None,
    noise: str | NoiseModel,
    keep: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The measurements ``Problem.simulate(index, seed=seed, noise=noise)`` draws, but only
    of the pairs ``keep(src, dst)`` selects, without ever holding all ``2 m`` of them: what a
    rank of an MPI run builds (``relest_opt.parallel.mpi``), in the memory of its own pairs.

    The true states are drawn whole (``n`` values), then the noise in chunks of
    :data:`SIMULATION_CHUNK` pairs from the same generator: numpy's uniform and normal draws
    are sequential, so the chunks are the one draw's values bit for bit (tested). Returns
    ``(pairs, src, dst, values, weights, truth)``, ``pairs`` the kept pairs' places in
    ``Problem.simulate``'s order. Scalar states and the built-in noise models only."""
    model = parse_noise(noise)
    if not isinstance(model, (Uniform, Gaussian, Noiseless)):
        raise InvalidProblem(
            "a block of a simulated problem draws the built-in noise models only "
            f"(uniform, gaussian, none), not {model!r}"
        )
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-1.0, 1.0, index.n)
    m = index.m
    kept: list[tuple[np.ndarray, ...]] = []
    for start in range(0, 2 * m, SIMULATION_CHUNK):
        stop = min(start + SIMULATION_CHUNK, 2 * m)
        draws = model.sample(rng, stop - start)
        place = np.arange(start, stop)
        edge = np.where(place < m, place, place - m)
        forward = place < m
        src = np.where(forward, index.edge_u[edge], index.edge_v[edge])
        dst = np.where(forward, index.edge_v[edge], index.edge_u[edge])
        chosen = np.flatnonzero(keep(src, dst))
        given = None if index.weights is None else index.weights[edge[chosen]]
        weights, values = _measured(truth, src[chosen], dst[chosen], draws[chosen], given)
        kept.append((place[chosen], src[chosen], dst[chosen], values, weights))
    pairs, src, dst, values, weights = (np.concatenate(parts) for parts in zip(*kept, strict=True))
    return pairs, src, dst, values, weights, truth


def _label_index(index: GraphIndex, label: Hashable) -> int:
    try:
        return index.index[label]
    except (KeyError, TypeError):
        raise InvalidProblem(f"anchor {label!r} is not a node of the graph") from None


def _anchor_map(index: GraphIndex, anchors: Any) -> dict[int, float] | None:
    """``{node index: value}`` from ``{label: value}``, checked."""
    if anchors is None:
        return None
    if not isinstance(anchors, Mapping):
        raise InvalidProblem(
            f"anchors must be a mapping {{label: known value}}, got {type(anchors).__name__}"
        )
    known: dict[int, Any] = {}
    for label, value in anchors.items():
        entries = np.atleast_1d(np.asarray(value, dtype=object)).ravel()
        number = all(
            isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            for v in entries
        )
        if not number or not entries.size or not all(math.isfinite(float(v)) for v in entries):
            raise InvalidProblem(f"anchor {label!r} has value {value!r}; give a finite number")
        if max(abs(float(v)) for v in entries) > SAFE_HIGH:
            raise InvalidProblem(f"anchor {label!r} value {value!r} exceeds {SAFE_HIGH:g}")
        vector = np.asarray(entries, dtype=float)
        known[_label_index(index, label)] = float(vector[0]) if np.ndim(value) == 0 else vector
    if len(known) >= index.n:
        raise InvalidProblem("every node is an anchor: there is nothing to estimate")
    return known


def _anchor_arrays(
    index: GraphIndex, anchors: Mapping[int, float] | None
) -> tuple[np.ndarray, np.ndarray]:
    if not anchors:
        return _frozen(np.zeros(0, dtype=np.int64)), _frozen(np.zeros(0))
    order = sorted(anchors)
    try:
        values = np.array([anchors[i] for i in order], dtype=float)
    except ValueError:
        raise InvalidProblem(
            "anchor values must all be numbers or all vectors of one length"
        ) from None
    return _frozen(np.array(order, dtype=np.int64)), _frozen(values)


def _outside_the_package() -> int:
    """The ``stacklevel`` of the first caller outside relest_opt (warnings point there)."""
    frame, level = sys._getframe(1), 1
    package = str(Path(__file__).resolve().parents[1])
    while frame is not None and str(Path(frame.f_code.co_filename).resolve()).startswith(package):
        frame, level = frame.f_back, level + 1
    return level


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def _states_vector(index: GraphIndex, states: Any) -> np.ndarray:
    if isinstance(states, Mapping):
        missing = [label for label in index.nodes if label not in states]
        if missing:
            raise InvalidProblem(
                f"states has no value for {len(missing)} node(s), e.g. {missing[0]!r}"
            )
        extra = [label for label in states if label not in index.index]
        if extra:
            raise InvalidProblem(f"states names node {extra[0]!r}, which is not in the graph")
        states = [states[label] for label in index.nodes]
    try:
        truth = np.asarray(states, dtype=float)
    except (TypeError, ValueError):
        raise InvalidProblem("states must be numbers, one per node") from None
    if truth.shape != (index.n,) and not (
        truth.ndim == 2 and truth.shape[0] == index.n and truth.shape[1] in (2, 3)
    ):
        raise InvalidProblem(
            f"states has shape {truth.shape}, but the graph has {index.n} nodes; pass one "
            "value per node (or one vector of 2 or 3 numbers per node)"
        )
    if not np.all(np.isfinite(truth)):
        raise InvalidProblem("states contains NaN or infinite entries")
    return truth


def _index_array(name: str, raw: Any) -> np.ndarray:
    array = np.asarray(raw)
    if array.ndim != 1 or not (array.size == 0 or np.issubdtype(array.dtype, np.integer)):
        raise InvalidProblem(f"{name} must be a 1-D array of integer node indices")
    return array.astype(np.int64, copy=False)


def _value_array(raw: Any, size: int) -> np.ndarray:
    """``values`` of :meth:`Problem.from_arrays`: ``(size,)`` or ``(size, d)``, ``d = 2, 3``,
    finite."""
    try:
        array = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise InvalidProblem("values must be numbers") from None
    if array.ndim != 2:
        return _finite_array("values", array, size)
    if array.shape[0] != size or array.shape[1] not in (2, 3):
        raise InvalidProblem(
            f"values has shape {array.shape}, expected ({size},) or ({size}, d) with d = 2 or "
            "3: one value or one vector per pair"
        )
    bad = np.flatnonzero(~np.all(np.isfinite(array), axis=1))
    if bad.size:
        raise InvalidProblem(f"values[{bad[0]}] is {array[bad[0]]}; values must be finite")
    return array


def _finite_array(name: str, raw: Any, size: int) -> np.ndarray:
    try:
        array = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise InvalidProblem(f"{name} must be numbers") from None
    if array.shape != (size,):
        raise InvalidProblem(f"{name} has shape {array.shape}, expected ({size},): one per pair")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise InvalidProblem(f"{name}[{bad[0]}] is {array[bad[0]]}; {name} must be finite")
    return array


def _pair_indices(index: GraphIndex, keys: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    lookup = index.index
    src = np.empty(len(keys), dtype=np.int64)
    dst = np.empty(len(keys), dtype=np.int64)
    for k, key in enumerate(keys):
        if not (isinstance(key, tuple) and len(key) == 2):
            raise InvalidProblem(
                f"measurement key {key!r} is not a pair; keys are (i, j) tuples meaning "
                "'i measured x_j - x_i'"
            )
        for end, target in zip(key, (src, dst), strict=True):
            if end not in lookup:
                raise InvalidProblem(
                    f"measurement {key!r} names node {end!r}, which is not in the graph"
                )
            target[k] = lookup[end]
    loops = np.flatnonzero(src == dst)
    if loops.size:
        raise InvalidProblem(
            f"measurement {keys[loops[0]]!r} pairs a node with itself; measure neighbours only"
        )
    codes = _edge_codes(index.n, src, dst)
    edges = _edge_codes(index.n, index.edge_u, index.edge_v)
    not_edges = np.flatnonzero(~np.isin(codes, edges))
    if not_edges.size:
        raise InvalidProblem(
            f"measurement {keys[not_edges[0]]!r} is on a pair that is not an edge of the "
            f"graph ({not_edges.size} such); add the edge to the graph or drop the measurement"
        )
    return src, dst


def _check_pairs_cover_edges(index: GraphIndex, src: np.ndarray, dst: np.ndarray) -> None:
    measured = _edge_codes(index.n, src, dst)
    edges = _edge_codes(index.n, index.edge_u, index.edge_v)
    bare = np.flatnonzero(~np.isin(edges, measured))
    if bare.size:
        u, v = index.nodes[index.edge_u[bare[0]]], index.nodes[index.edge_v[bare[0]]]
        raise InvalidProblem(
            f"edge ({u!r}, {v!r}) has no measurement ({bare.size} edge(s) unmeasured); "
            "measure it in at least one direction or remove the edge from the graph"
        )


def _edge_codes(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.minimum(a, b) * n + np.maximum(a, b)


def _finite_values(what: str, keys: list[Any], raw: list[Any], vectors: bool = False) -> np.ndarray:
    """Finite numbers, one per key; with ``vectors``, equally long vectors of 2 or 3 numbers
    are accepted too (relative positions: an ``(m, d)`` array)."""
    try:
        values = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        if vectors:
            sequences = [isinstance(v, (list, tuple, np.ndarray)) for v in raw]
            lengths = {np.size(v) for v, seq in zip(raw, sequences, strict=True) if seq}
            if any(sequences) and (not all(sequences) or len(lengths) > 1):
                raise InvalidProblem(
                    f"{what}s must all be numbers or all vectors of one length (d = 2 or 3)"
                ) from None
        bad = next(k for k, v in zip(keys, raw, strict=True) if not _is_number(v))
        raise InvalidProblem(f"{what} of {bad!r} is not a number") from None
    vector = vectors and values.ndim == 2 and values.shape[0] == len(keys)
    if vector and values.shape[1] not in (2, 3):
        raise InvalidProblem(
            f"vector {what}s must have 2 or 3 coordinates (relative positions), got "
            f"{values.shape[1]}"
        )
    if values.shape != (len(keys),) and not vector:
        raise InvalidProblem(
            f"each {what} must be a single number"
            + (" or a vector of 2 or 3 numbers, the same length for all" if vectors else "")
        )
    bad = np.flatnonzero(~np.all(np.isfinite(values.reshape(len(keys), -1)), axis=1))
    if bad.size:
        raise InvalidProblem(
            f"{what} of {keys[bad[0]]!r} is {values[bad[0]]}; {what}s must be finite "
            f"({bad.size} are not)"
        )
    return values


def _weights_for(keys: list[Any], weights: Any) -> np.ndarray:
    if not isinstance(weights, Mapping):
        raise InvalidProblem(
            "weights must be a mapping {(i, j): inverse variance} with the measurements' keys"
        )
    missing = [k for k in keys if k not in weights]
    if missing:
        raise InvalidProblem(f"no weight for measurement {missing[0]!r}; give every one a weight")
    measured = set(keys)
    extra = [k for k in weights if k not in measured]
    if extra:
        raise InvalidProblem(f"weight given for {extra[0]!r}, which has no measurement")
    w = _finite_values("weight", keys, [weights[k] for k in keys])
    bad = np.flatnonzero(w <= 0)
    if bad.size:
        raise InvalidProblem(
            f"weight of {keys[bad[0]]!r} is {w[bad[0]]}; weights are inverse variances and "
            "must be > 0"
        )
    return w


def _is_number(value: Any) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True
