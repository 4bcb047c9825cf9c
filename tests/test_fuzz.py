"""Fuzzing the two invariants over every solver and hostile data (hypothesis).

1. Every refusal is the project's own error type (a ``RelestError``).
2. ``converged`` is never a wrong answer: the estimate is within the bound that its claimed
   residual implies, ``||x - x*|| <= tol ||x~|| / (2 l_1)`` in the common gauge (``l_1``: the
   smallest nonzero eigenvalue of ``L``), and within the core's certified relative error
   (``ERROR_BOUND_LIMIT`` in the degree-weighted norm, ``relest_opt.core.certify``), against an
   exact reference computed with rational arithmetic.

Data include NaN, inf, +-1e308, subnormals, -0.0 and weights from 1e-12 to 1e12.
``RELEST_FUZZ_EXAMPLES`` sets the number of problems (default 50 problems, each solved by every
solver; the issue's 1000 were run by hand).
"""

import math
import os
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import relest_opt as ro
from relest_opt.core.certify import ERROR_BOUND_LIMIT

EXAMPLES = int(os.environ.get("RELEST_FUZZ_EXAMPLES", "50"))
# every solver on every problem, but gossip-edge: its ergodic average needs 10^5 ticks even on
# 3 nodes and never claims 1e-8 (the conformance kit checks it)
SOLVERS = sorted(set(ro.available_solvers()) - {"gossip-edge"})


def _log_uniform(low: int, high: int) -> st.SearchStrategy[float]:
    return st.builds(lambda e, m: m * 10.0**e, st.integers(low, high), st.floats(1.0, 9.99))


EXTREMES = [0.0, -0.0, 5e-324, -5e-324, 1e-308, 1e-200, 1e-150, 1e150, 1e200, 1e308, -1e308]
NON_FINITE = [float("nan"), float("inf"), float("-inf")]
REGIMES = {  # values, weights: each problem draws one regime, then every measurement from it
    "plain": (st.floats(-10.0, 10.0), st.just(1.0)),
    "weighted": (st.floats(-10.0, 10.0), st.floats(0.1, 10.0)),
    "spread": (st.floats(-10.0, 10.0), _log_uniform(-12, 11)),
    "tiny": (st.one_of(_log_uniform(-310, -150), st.sampled_from(EXTREMES[:5])), st.just(1.0)),
    "huge": (_log_uniform(100, 200), _log_uniform(100, 200)),
    "hostile": (
        st.one_of(st.floats(-10.0, 10.0), st.sampled_from(EXTREMES + NON_FINITE)),
        st.one_of(st.just(1.0), st.sampled_from([1e-200, 1e200, 5e-324, 0.0, -1.0, *NON_FINITE])),
    ),
}


@st.composite
def problems(draw):
    n = draw(st.integers(2, 6))
    parents = [draw(st.integers(0, v - 1)) for v in range(1, n)]
    edges = {(p, v) for v, p in zip(range(1, n), parents, strict=True)}
    edges |= {(i, j) for i in range(n) for j in range(i + 1, n) if draw(st.booleans()) and n > 2}
    values, weighting = REGIMES[draw(st.sampled_from(sorted(REGIMES)))]
    measurements, weights = {}, {}
    for i, j in sorted(edges):
        directions = draw(st.sampled_from([[(i, j)], [(j, i)], [(i, j), (j, i)]]))
        for pair in directions:
            measurements[pair] = draw(values)
            weights[pair] = draw(weighting)
    return n, sorted(edges), measurements, weights


def _exact_minimum_norm(n, measurements, weights):
    """x* of the weighted normal equations in exact rational arithmetic, and the residual's
    scale ``||x~||`` (1 when ``x~ = 0``), as the core defines it, computed independently."""
    L = [[Fraction(0)] * n for _ in range(n)]
    b = [Fraction(0)] * n
    for (i, j), value in measurements.items():
        w, y = Fraction(weights[(i, j)]), Fraction(value)
        half = w / 2
        L[i][i] += half
        L[j][j] += half
        L[i][j] -= half
        L[j][i] -= half
        b[j] += w * y / 2  # 2 L x = x~ with x~_j += w y, x~_i -= w y
        b[i] -= w * y / 2
    A = [[*row[1:], b[k]] for row, k in zip(L, range(n), strict=True)][1:]  # ground node 0
    m = n - 1
    for col in range(m):
        pivot = next(r for r in range(col, m) if A[r][col] != 0)
        A[col], A[pivot] = A[pivot], A[col]
        for r in range(m):
            if r != col and A[r][col] != 0:
                factor = A[r][col] / A[col][col]
                A[r] = [a - factor * c for a, c in zip(A[r], A[col], strict=True)]
    x = [Fraction(0)] + [A[k][m] / A[k][k] for k in range(m)]
    mean = sum(x) / n
    scale = math.hypot(*(float(2 * v) for v in b)) or 1.0  # ||x~||, never under/overflowing
    return np.array([float(v - mean) for v in x]), scale


@pytest.mark.filterwarnings("ignore::relest_opt.PrecisionWarning")
@settings(
    max_examples=EXAMPLES,
    derandomize=True,  # the same problems every run: a native backend that hangs on a random
    # one (casadi-highs looped on a 5-node graph with weights over 1e-12..5e3) cannot be
    # interrupted in-process, and CI must not depend on the draw
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(problems())
def test_no_wrong_answer_is_called_converged_and_every_refusal_is_ours(data):
    import networkx as nx

    n, edges, measurements, weights = data
    graph = nx.Graph(edges)
    graph.add_nodes_from(range(n))
    try:
        problem = ro.Problem.from_measurements(graph, measurements, weights)
    except Exception as exc:
        assert isinstance(exc, ro.RelestError), f"{type(exc).__name__}: {exc}"
        return
    exact, scale = _exact_minimum_norm(n, measurements, weights)
    for name in SOLVERS:
        _check(problem, name, exact, scale)


def _options(solver):
    """The solver's tight settings (the conformance kit's, for the robust solvers: a scale
    beyond every residual, where their optimum is x*), and at most 20,000 iterations
    (gossip's default 10^7 ticks take minutes on a problem whose tolerance is out of reach)."""
    kit = solver.conformance_options
    options = dict(solver.tight_options if kit is None else kit)
    default = solver.defaults.get("max_iter")
    if isinstance(default, int) and default > 20_000:
        options["max_iter"] = 20_000
    return options


def _check(problem, name, exact, scale):
    n = problem.n
    solver = ro.get_solver(name)
    try:
        sol = ro.solve(problem, name, **_options(solver))
    except Exception as exc:
        assert isinstance(exc, ro.RelestError), f"{name}: {type(exc).__name__}: {exc}"
        return
    if not sol.converged:
        return
    order = [problem.nodes.index(k) for k in range(n)]
    x = sol.x[order] - sol.x[order].mean()
    L = problem.normal.L.toarray()
    largest = np.abs(L).max()
    eigenvalues = np.linalg.eigvalsh(L / largest) * largest
    kappa = eigenvalues[-1] / eigenvalues[1]
    error = float(np.linalg.norm(x - exact))
    # ||2 L (x - x*)|| = r * S with S = problem.residual_scale, and x - x* is orthogonal to 1,
    # so a residual r <= tol bounds the error by tol * S / (2 l_1); plus rounding.
    size = max(float(np.linalg.norm(exact)), float(np.linalg.norm(x)))
    bound = 1.05 * sol.residual_tol * scale / (2 * eigenvalues[1])
    bound += 64 * np.finfo(float).eps * kappa * size
    assert error <= bound or error == 0.0, (
        f"{name} converged (residual {sol.residual:.2e}) {error:.3e} away from x*, bound "
        f"{bound:.3e}, kappa {kappa:.2e}"
    )
    if np.any(exact != 0.0):  # and the core's certificate: relative error in the D-norm
        d, unit = np.diag(L)[order] / largest, np.abs(exact).max()  # subnormals square to 0
        relative = _d_norm((x - exact) / unit, d) / _d_norm(exact / unit, d)
        assert relative <= 1.01 * ERROR_BOUND_LIMIT, (
            f"{name} converged {relative:.2e} away from x* (degree-weighted, relative), "
            f"beyond the certified {ERROR_BOUND_LIMIT}; error bound {sol.error_bound:.2e}"
        )


def _d_norm(v, d):
    """``||D^1/2 v||`` with the constant removed in the ``D`` inner product."""
    centred = v - (d @ v) / d.sum()
    return float(np.sqrt(d @ centred**2))
