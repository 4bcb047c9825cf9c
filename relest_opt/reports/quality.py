"""``relest-opt quality``: how good the estimate is, not how fast it came.

Sections (each measured when the command runs; ``docs/design.md`` and
:mod:`relest_opt.quality.uncertainty` give the formulas):

1. The error-scaling laws (Barooah and Hespanha, IEEE Trans. Inf. Theory 2009): a node's
   variance is its effective resistance to the anchor, linear in the distance on a path
   (``R = d``), logarithmic on a 2-D grid (``R ~ (ln d + gamma + ln 8 / 2) / pi`` on the infinite
   lattice) and bounded on a 3-D grid (``R -> 2 G(0) = 0.5055`` with Watson's ``G(0) = 0.25273``;
   ``R ~ 0.5055 - 1 / (2 pi d)``), measured on finite grids anchored at their centre.
2. The uncertainty computation: exact (selected inversion) and estimated (random projections,
   with stated standard errors) against GTSAM's ``Marginals`` on a 100 x 100 grid and the
   ``w10000`` data set, and the estimate's error bars against exact on 10^5 nodes.
3. A variance map of a real road network (pygsp's Minnesota).
4. The estimators' quality: RMS error against the true states over noise draws, beside what
   the covariance predicts (the Cramer-Rao bound for Gaussian noise), for the centralized
   solution and the distributed schemes at their stopping points.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import relest_opt as ro
from relest_opt import datasets
from relest_opt.bench.environment import describe_machine, machine_info
from relest_opt.reports.common import pyplot, write_readme

GAMMA = 0.5772156649015329  # Euler's constant
WATSON_G0 = 0.2527310098  # the simple cubic lattice's Green's function at 0 (Watson 1939)
SEED = 0
REPEATS = 3  # timings: the median of 3 runs, ours then GTSAM's, in one process


def _lattice(sides: tuple[int, ...]) -> ro.Problem:
    """A 1-, 2- or 3-D grid, one unit-weight measurement per edge (values 0: the variance
    does not depend on them)."""
    ids = np.arange(math.prod(sides)).reshape(sides)
    src, dst = [], []
    for axis in range(len(sides)):
        head = [slice(None)] * len(sides)
        tail = [slice(None)] * len(sides)
        head[axis], tail[axis] = slice(1, None), slice(None, -1)
        src.append(ids[tuple(tail)].ravel())
        dst.append(ids[tuple(head)].ravel())
    u, v = np.concatenate(src), np.concatenate(dst)
    return ro.Problem.from_arrays(u, v, np.zeros(u.size), n=ids.size)


def scaling_laws(log: Callable[[str], None]) -> list[dict[str, Any]]:
    """Variance to a central anchor against the distance along an axis, per dimension."""
    # reach: half the way to the boundary, whose free faces add resistance near them
    cases = [("path", (4001,), 2000), ("2-D grid", (201, 201), 50), ("3-D grid", (41,) * 3, 10)]
    results = []
    for name, sides, reach in cases:
        problem = _lattice(sides)
        centre = np.ravel_multi_index(tuple(s // 2 for s in sides), sides)
        along = [
            np.ravel_multi_index((sides[0] // 2 + d, *(s // 2 for s in sides[1:])), sides)
            for d in range(1, reach + 1)
        ]
        start = time.perf_counter()
        if len(sides) < 3:
            variance = ro.uncertainty(problem, anchors=[int(centre)]).variance[along]
        else:  # one solve per node on the axis
            pairs = [(int(i), int(i)) for i in along]
            variance = ro.covariance(problem, pairs, anchors=[int(centre)])
        seconds = time.perf_counter() - start
        d = np.arange(1, reach + 1, dtype=float)
        predicted = _law(len(sides), d)
        log(f"scaling law {name}: n={problem.n}, {seconds:.1f} s")
        results.append(
            {"name": name, "n": problem.n, "d": d, "variance": variance, "predicted": predicted}
        )
    return results


def _law(dimension: int, d: np.ndarray) -> np.ndarray:
    if dimension == 1:
        return d
    if dimension == 2:
        return (np.log(d) + GAMMA + 0.5 * math.log(8.0)) / math.pi
    return 2.0 * WATSON_G0 - 1.0 / (2.0 * math.pi * d)


def timing(log: Callable[[str], None]) -> list[dict[str, Any]]:
    """Exact, estimate and GTSAM Marginals on the 100 x 100 grid and on w10000."""
    ro.uncertainty(_lattice((3, 3)))  # compile (or load) the numba kernel before timing
    cases = [("100 x 100 grid", _lattice((100, 100)))]
    if datasets.available().get("w10000") is None:
        cases.append(("w10000 (x)", datasets.load("w10000")))
    rows = []
    for name, problem in cases:
        anchor = problem.nodes[0]
        runs = [ro.uncertainty(problem, anchors=[anchor]) for _ in range(REPEATS)]
        exact = sorted(runs, key=lambda r: r.seconds)[REPEATS // 2]  # the median run
        estimate = ro.uncertainty(problem, "estimate", anchors=[anchor], probes=200, seed=SEED)
        row = {
            "case": name,
            "n": problem.n,
            "exact_s": exact.seconds,
            "estimate_s": estimate.seconds,
            "estimate_error": _relative(estimate.variance, exact.variance),
            "coverage": _coverage(estimate, exact.variance),
            "gtsam_s": None,
            "gtsam_error": None,
        }
        gtsam = [_gtsam_marginals(problem) for _ in range(REPEATS)]
        if gtsam[0] is not None:
            seconds, variance = sorted(gtsam, key=lambda g: g[0])[REPEATS // 2]
            row["gtsam_s"], row["gtsam_error"] = seconds, _relative(variance, exact.variance)
        log(f"uncertainty timing {name}: exact {exact.seconds:.2f} s, gtsam {row['gtsam_s']}")
        rows.append(row)
    return rows


def large_estimate(log: Callable[[str], None]) -> dict[str, Any]:
    """The estimate's error bars against exact at 10^5 nodes (316 x 316 grid)."""
    problem = _lattice((316, 316))
    exact = ro.uncertainty(problem)
    estimate = ro.uncertainty(problem, "estimate", probes=100, seed=SEED)
    log(f"10^5 estimate: exact {exact.seconds:.1f} s, estimate {estimate.seconds:.1f} s")
    return {
        "n": problem.n,
        "exact_s": exact.seconds,
        "estimate_s": estimate.seconds,
        "coverage": _coverage(estimate, exact.variance),
        "median_error": float(
            np.median(np.abs(estimate.variance - exact.variance) / exact.variance)
        ),
        "probes": estimate.probes,
    }


def _kernel_name() -> str:
    try:
        import numba
    except ImportError:
        return "numpy (numba not installed: `pip install 'relest-opt[fast]'` is ~7x faster)"
    return f"compiled by numba {numba.__version__} (compiled before timing)"


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    free = b > 0
    return float(np.max(np.abs(a[free] - b[free]) / b[free]))


def _coverage(estimate: ro.Uncertainty, exact: np.ndarray) -> float:
    free = exact > 0
    return float(np.mean(np.abs(estimate.variance - exact)[free] <= 3.0 * estimate.error[free]))


def _gtsam_marginals(problem: ro.Problem) -> tuple[float, np.ndarray] | None:
    """GTSAM 4.3's ``Marginals`` with a prior of sigma 1e-6 on the anchor (node index 0), one
    ``marginalCovariance`` per key; None when GTSAM is not installed."""
    try:
        import gtsam
    except ImportError:
        return None
    sigma = 1e-6
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    models: dict[float, Any] = {}
    for s, d, y, w in zip(problem.src, problem.dst, problem.values, problem.weights, strict=True):
        model = models.setdefault(float(w), gtsam.noiseModel.Isotropic.Precision(1, float(w)))
        graph.add(gtsam.BetweenFactorDouble(int(s), int(d), float(y), model))
    graph.add(gtsam.PriorFactorDouble(0, 0.0, gtsam.noiseModel.Isotropic.Sigma(1, sigma)))
    for k in range(problem.n):
        values.insert(k, 0.0)
    start = time.perf_counter()
    marginals = gtsam.Marginals(graph, values)
    variance = np.array([marginals.marginalCovariance(k)[0, 0] for k in range(problem.n)])
    return time.perf_counter() - start, variance - sigma**2


def estimator_quality(log: Callable[[str], None], draws: int = 50) -> list[dict[str, Any]]:
    """RMS error against the truth (common gauge: means removed) over ``draws`` Gaussian
    noise draws, beside ``sigma sqrt(mean diag Sigma)``, per estimator at its stopping point."""
    rows = []
    for spec in ("ring:100", "grid:10:10", "expander:100:4"):
        index = ro.graphs.index_from_spec(spec)
        base = ro.Problem.simulate(index, seed=SEED, noise="gaussian:0.1")
        predicted = 0.1 * math.sqrt(float(np.mean(ro.uncertainty(base).variance)))
        central = None
        for name in ("sparse-direct", "sigma-eta", "chebyshev", "heavy-ball", "min-norm-consensus"):
            errors, statuses = [], set()
            for draw in range(draws):
                problem = ro.Problem.simulate(index, seed=draw, noise="gaussian:0.1")
                solution = ro.solve(problem, name)
                truth = problem.true_states - problem.true_states.mean()
                estimate = solution.x - solution.x.mean()
                errors.append(float(np.sqrt(np.mean((estimate - truth) ** 2))))
                statuses.add(str(solution.status))
            rms = float(np.sqrt(np.mean(np.square(errors))))
            central = rms if central is None else central
            rows.append(
                {
                    "graph": spec,
                    "estimator": name,
                    "rms": rms,
                    "predicted": predicted,
                    "excess": rms - central,
                    "statuses": ", ".join(sorted(statuses)),
                }
            )
        log(f"estimator quality {spec}: done")
    return rows


def write(out: Path, log: Callable[[str], None] = lambda _: None) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    laws = scaling_laws(log)
    times = timing(log)
    large = large_estimate(log)
    quality = estimator_quality(log)
    figures = [_law_figure(laws, out), *_map_figure(out, log)]
    lines = [
        "# Estimation quality: uncertainty, scaling laws, estimators against the truth",
        "",
        f"Generated by `relest-opt quality`; do not edit by hand. Seed {SEED}. Machine: "
        + describe_machine(machine_info())
        + ".",
        "",
        "Weights are inverse noise variances; a node's variance is the diagonal of the "
        "estimate's covariance `(C^T W C)^+` (minimum-norm gauge) or of the reduced inverse "
        "when nodes are anchored (`ro.uncertainty`).",
        "",
        "## The error-scaling laws",
        "",
        "Unit-weight lattices anchored at their centre; variance of the node `d` steps away "
        "along an axis, against the infinite lattice's effective resistance.",
        "",
        "| graph | n | d | measured | predicted | measured / predicted |",
        "|---|---|---|---|---|---|",
    ]
    for law in laws:
        reach = len(law["d"])
        for d in sorted({1, max(2, reach // 10), reach // 2, reach}):
            k = d - 1
            lines.append(
                f"| {law['name']} | {law['n']} | {d} | {law['variance'][k]:.4f} | "
                f"{law['predicted'][k]:.4f} | {law['variance'][k] / law['predicted'][k]:.3f} |"
            )
    lines += ["", *_law_findings(laws), ""]
    lines += [
        "## Computing the uncertainty",
        "",
        f"Selected inversion: {_kernel_name()}. "
        "All variances with one anchor (node 0). GTSAM: `Marginals` with a prior of sigma 1e-6 "
        "on the anchor, one `marginalCovariance` per key. Times: median of 3 runs each, in one "
        "process, threads not pinned (SuperLU and the selected inversion run on one thread; "
        "GTSAM may use its TBB threads). Error: largest relative difference "
        "from exact. Coverage: the fraction of nodes whose exact variance lies within 3 "
        "stated standard errors of the estimate (200 probes).",
        "",
        "| case | n | exact s | estimate s | estimate error | coverage | GTSAM s | GTSAM error "
        "| GTSAM / exact |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in times:
        ratio = row["gtsam_s"] / row["exact_s"] if row["gtsam_s"] else None
        lines.append(
            f"| {row['case']} | {row['n']} | {row['exact_s']:.2f} | {row['estimate_s']:.2f} | "
            f"{row['estimate_error']:.2e} | {row['coverage']:.3f} | {_fmt(row['gtsam_s'])} | "
            f"{_fmt(row['gtsam_error'], '.1e')} | {_fmt(ratio, '.0f')}x |"
        )
    lines += [
        "",
        f"At 10^5 nodes (316 x 316 grid, minimum-norm gauge): exact {large['exact_s']:.1f} s, "
        f"estimate ({large['probes']} probes) {large['estimate_s']:.1f} s, median relative "
        f"error {large['median_error']:.3f}, coverage at 3 standard errors "
        f"{large['coverage']:.4f}.",
        "",
        "## Estimators against the truth",
        "",
        "Gaussian noise, sigma 0.1, 50 draws per graph (seeds 0-49); RMS error of each "
        "estimator's returned x against the true states, both with their means removed, "
        "beside `sigma sqrt(mean diag Sigma)`, the Cramer-Rao bound of this linear Gaussian "
        "model in that gauge (the least-squares estimate attains it). For uniform noise the "
        "least-squares estimate has the same covariance (it is the best linear unbiased "
        "estimator), but the Cramer-Rao bound does not apply (the uniform density is not "
        "smooth) and nonlinear estimators can do better. The distributed schemes stop at "
        "their default tolerance; the excess over the centralized RMS is what stopping "
        "early adds.",
        "",
        "| graph | estimator | RMS error | predicted | RMS / predicted | excess over "
        "centralized | statuses |",
        "|---|---|---|---|---|---|---|",
        *(
            f"| {r['graph']} | `{r['estimator']}` | {r['rms']:.5f} | {r['predicted']:.5f} | "
            f"{r['rms'] / r['predicted']:.3f} | {r['excess']:.1e} | {r['statuses']} |"
            for r in quality
        ),
        "",
    ]
    return write_readme(out, lines, figures)


def _law_findings(laws: list[dict[str, Any]]) -> list[str]:
    path, grid2, grid3 = laws
    middle = slice(4, len(grid2["d"]) // 2)  # d = 5 .. reach / 2: past d = 1, off the boundary
    slope = np.polyfit(np.log(grid2["d"][middle]), grid2["variance"][middle], 1)[0]
    return [
        f"- Path: variance grows linearly, {path['variance'][-1]:.1f} at d = "
        f"{len(path['d'])} (predicted {path['predicted'][-1]:.0f}).",
        f"- 2-D grid: slope of variance against ln d over d = 5..{len(grid2['d']) // 2}: "
        f"{slope:.4f} (predicted 1/pi = {1 / math.pi:.4f}).",
        f"- 3-D grid: variance levels off at {grid3['variance'][-1]:.4f} by d = "
        f"{len(grid3['d'])} (infinite lattice: {2 * WATSON_G0:.4f} at d = infinity).",
        "- Near d = 1 the 2-D and 3-D laws are asymptotic, not exact (the infinite lattices "
        "give exactly 1/2 and 1/3 there).",
    ]


def _law_figure(laws: list[dict[str, Any]], out: Path) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, law in zip(axes, laws, strict=True):
        every = max(1, len(law["d"]) // 40)  # at most ~40 markers a panel
        ax.plot(law["d"], law["predicted"], "-", color="0.3", label="infinite lattice")
        ax.plot(
            law["d"][::every],
            law["variance"][::every],
            "o",
            ms=4,
            color="tab:blue",
            label="measured",
        )
        if law["name"] == "3-D grid":
            ax.axhline(2 * WATSON_G0, ls="--", color="0.6", label="limit 2 G(0) = 0.5055")
            ax.legend(loc="lower right")
        ax.set_title(f"{law['name']} (n = {law['n']})")
        ax.set_xlabel("distance from the anchor (hops)")
        if law["name"] == "2-D grid":
            ax.set_xscale("log")
    axes[0].set_ylabel("error variance (unit noise)")
    axes[0].legend()
    fig.suptitle("How does a node's error variance grow with its distance from the anchor?")
    fig.tight_layout()
    path = out / "scaling_laws.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _map_figure(out: Path, log: Callable[[str], None]) -> list[Path]:
    if datasets.available().get("minnesota") is not None:
        return []
    xs = datasets.load("minnesota", coordinate="x")
    ys = datasets.load("minnesota", coordinate="y")
    anchor = int(np.argmin(np.hypot(*(np.c_[xs.true_states, ys.true_states] - [-93.1, 45.0]).T)))
    result = ro.uncertainty(xs, anchors=[xs.nodes[anchor]])
    sigma = float(xs.origin["noise_sigma"])
    std = np.sqrt(result.variance)  # in units of one measurement's noise sd
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 6.5))
    segments = np.stack(
        [
            np.c_[xs.true_states[xs.src], ys.true_states[xs.src]],
            np.c_[xs.true_states[xs.dst], ys.true_states[xs.dst]],
        ],
        axis=1,
    )
    from matplotlib.collections import LineCollection

    ax.add_collection(LineCollection(segments, colors="0.85", linewidths=0.5))
    dots = ax.scatter(xs.true_states, ys.true_states, c=std, s=6, cmap="viridis")
    ax.plot(xs.true_states[anchor], ys.true_states[anchor], "r*", ms=14, label="anchor")
    fig.colorbar(dots, ax=ax, shrink=0.8, label="sd of the estimate / sd of one measurement")
    ax.set_title(f"How uncertain is each node's estimate?\nMinnesota roads, n = {xs.n}")
    ax.set_xlabel(f"longitude (measurement noise sd {sigma:.1e} degrees)")
    ax.set_ylabel("latitude")
    ax.set_aspect("equal")
    ax.legend(loc="lower left")
    fig.tight_layout()
    path = out / "minnesota_uncertainty.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    log(f"minnesota map: exact {result.seconds:.2f} s")
    return [path]


def _fmt(value: Any, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)
