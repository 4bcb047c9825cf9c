"""``reports/quality/``: how good the estimate is, not how fast it came (``relest-opt quality``).

The runs come from the sweep definition ``quality`` (``benchmarks/sweeps/quality.toml``), run
by the one sweep engine into a results store; :func:`write` renders their records
(``docs/design.md`` and :mod:`relest_opt.quality.uncertainty` give the formulas). Sections:

1. The error-scaling laws (Barooah and Hespanha, IEEE Trans. Inf. Theory 2009): a node's
   variance is its effective resistance to the anchor, linear in the distance on a path
   (``R = d``), logarithmic on a 2-D grid (``R ~ (ln d + gamma + ln 8 / 2) / pi`` on the infinite
   lattice) and bounded on a 3-D grid (``R -> 2 G(0) = 0.5055`` with Watson's ``G(0) = 0.25273``;
   ``R ~ 0.5055 - 1 / (2 pi d)``), measured on finite grids anchored at their centre
   (measurement ``resistance-law``).
2. The uncertainty computation: exact (selected inversion) and estimated (random projections,
   with stated standard errors) against GTSAM's ``Marginals`` on a 100 x 100 grid and the
   ``w10000`` data set, timed side by side in one run, and the estimate's error bars against
   exact on 10^5 nodes (``uncertainty``).
3. A variance map of a real road network (pygsp's Minnesota, ``variance-map``).
4. The estimators' quality: RMS error against the true states over noise draws (a run per
   draw), beside what the covariance predicts (the Cramer-Rao bound for Gaussian noise), for
   the centralized solution and the distributed schemes at their stopping points
   (``truth-error``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from relest_opt.core.record import Record
from relest_opt.reports.common import describe_machines, provenance, pyplot, write_readme

SWEEP = "quality"
GAMMA = 0.5772156649015329  # Euler's constant
WATSON_G0 = 0.2527310098  # the simple cubic lattice's Green's function at 0 (Watson 1939)
SEED = 0
SIGMA = 0.1  # the noise sd of the estimator families (quality.toml: gaussian:0.1)
ESTIMATORS = ("sparse-direct", "sigma-eta", "chebyshev", "heavy-ball", "min-norm-consensus")


class Runs:
    """The sweep's records by graph family and measurement."""

    def __init__(self, records: Sequence[Record]) -> None:
        self.records = list(records)

    def families(self, measure: str) -> list[str]:
        """The graph families with runs of ``measure``, in the sweep's order."""
        return list(
            dict.fromkeys(r.family for r in self.records if r.info.get("measure") == measure)
        )

    def all(self, family: str, measure: str, label: str | None = None) -> list[Record]:
        return [
            r
            for r in self.records
            if r.family == family
            and r.info.get("measure") == measure
            and (label is None or r.label == label)
        ]

    def one(self, family: str, measure: str) -> Record:
        found = self.all(family, measure)
        if not found:
            raise ValueError(
                f"no record of {measure!r} on {family!r}: the report needs every run of the "
                f"sweep {SWEEP!r} (relest-opt quality)"
            )
        return found[0]


def scaling_laws(runs: Runs) -> list[dict[str, Any]]:
    """Variance to a central anchor against the distance along an axis, per dimension (the
    records' order is the runs', smallest first: sorted by dimension here)."""
    results = []
    for family in runs.families("resistance-law"):
        record = runs.one(family, "resistance-law")
        d = np.asarray(record.info["d"], dtype=float)
        sides = record.info["sides"]
        results.append(
            {
                "name": family,
                "n": record.n,
                "d": d,
                "variance": np.asarray(record.info["variance"]),
                "predicted": _law(len(sides), d),
                "dimension": len(sides),
            }
        )
    return sorted(results, key=lambda law: law["dimension"])  # path, 2-D, 3-D


def _law(dimension: int, d: np.ndarray) -> np.ndarray:
    if dimension == 1:
        return d
    if dimension == 2:
        return (np.log(d) + GAMMA + 0.5 * math.log(8.0)) / math.pi
    return 2.0 * WATSON_G0 - 1.0 / (2.0 * math.pi * d)


def timing(runs: Runs) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Exact, estimate and GTSAM Marginals (the runs that time GTSAM: the 100 x 100 grid and
    w10000), and the run in the minimum-norm gauge (the 316 x 316 grid)."""
    found = [r for r in runs.records if r.info.get("measure") == "uncertainty"]
    timed = [{"case": r.family, **r.info} for r in found if r.options.get("gtsam")]
    large = [r.info for r in found if r.options.get("anchored") is False]
    if not timed or not large:
        raise ValueError(
            f"the report needs the uncertainty runs beside GTSAM and in the minimum-norm gauge "
            f"of the sweep {SWEEP!r} (relest-opt quality)"
        )
    return timed, large[0]


def estimator_quality(runs: Runs) -> tuple[list[dict[str, Any]], int]:
    """RMS error against the truth over the draws (a run each), beside
    ``sigma sqrt(mean diag Sigma)``, per estimator at its stopping point; and the draws."""
    rows, draws = [], 0
    for family in runs.families("truth-error"):
        central = None
        for name in ESTIMATORS:
            found = [r for r in runs.all(family, "truth-error") if r.solver == name]
            if not found:
                raise ValueError(f"no truth-error run of {name!r} on {family!r}")
            draws = max(draws, len(found))
            errors = [r.info["rms"] for r in found]
            rms = float(np.sqrt(np.mean(np.square(errors))))
            central = rms if central is None else central
            base = min(found, key=lambda r: r.seed)  # seed 0: the variances are the draws'
            rows.append(
                {
                    "graph": family,
                    "estimator": name,
                    "rms": rms,
                    "predicted": SIGMA * math.sqrt(base.info["mean_variance"]),
                    "excess": rms - central,
                    "statuses": ", ".join(sorted({str(r.status) for r in found})),
                }
            )
    return rows, draws


def write(out: Path, records: Sequence[Record], command: str) -> list[Path]:
    """Write ``README.md`` and the figures under ``out`` from the records of the sweep
    ``quality``; return the paths written."""
    pyplot()  # the file-only backend, before any figure
    out.mkdir(parents=True, exist_ok=True)
    runs = Runs(records)
    laws = scaling_laws(runs)
    times, large = timing(runs)
    quality, draws = estimator_quality(runs)
    figures = [_law_figure(laws, out), *_map_figure(runs, out)]
    lines = [
        "# Estimation quality: uncertainty, scaling laws, estimators against the truth",
        "",
        f"Generated by `{command}`; do not edit by hand. {len(records)} runs of the sweep "
        f"`{SWEEP}`, each its own process.",
        "",
        f"- machines: {describe_machines(records)}",
        *provenance(records),
        f"- seed {SEED}; every number from relest_opt's public functions",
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
    repeats = len(times[0]["exact_seconds"])
    lines += ["", *_law_findings(laws), ""]
    lines += [
        "## Computing the uncertainty",
        "",
        f"Selected inversion: {times[0]['kernel']}. "
        "All variances with one anchor (node 0). GTSAM: `Marginals` with a prior of sigma 1e-6 "
        f"on the anchor, one `marginalCovariance` per key. Times: median of {repeats} runs "
        "each, side by side in one process (the run's), BLAS/OpenMP pinned as the provenance "
        "says (SuperLU and the selected inversion run on one thread; GTSAM may use its TBB "
        "threads). Error: largest relative difference "
        "from exact. Coverage: the fraction of nodes whose exact variance lies within 3 "
        f"stated standard errors of the estimate ({times[0]['probes']} probes).",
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
        f"Gaussian noise, sigma {SIGMA}, {draws} draws per graph (seeds 0-{draws - 1}, a run "
        "each); RMS error of each "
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


def _map_figure(runs: Runs, out: Path) -> list[Path]:
    found = [r for r in runs.records if r.info.get("measure") == "variance-map"]
    if not found:
        return []
    info = found[0].info
    x, y, std = np.asarray(info["x"]), np.asarray(info["y"]), np.asarray(info["sd"])
    src, dst = (np.asarray(e) for e in info["edges"])
    anchor = info["anchor"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 6.5))
    segments = np.stack([np.c_[x[src], y[src]], np.c_[x[dst], y[dst]]], axis=1)
    from matplotlib.collections import LineCollection

    ax.add_collection(LineCollection(segments, colors="0.85", linewidths=0.5))
    dots = ax.scatter(x, y, c=std, s=6, cmap="viridis")
    ax.plot(x[anchor], y[anchor], "r*", ms=14, label="anchor")
    fig.colorbar(dots, ax=ax, shrink=0.8, label="sd of the estimate / sd of one measurement")
    ax.set_title(f"How uncertain is each node's estimate?\n{found[0].family}, n = {x.size}")
    ax.set_xlabel(f"longitude (measurement noise sd {info['noise_sigma']:.1e} degrees)")
    ax.set_ylabel("latitude")
    ax.set_aspect("equal")
    ax.legend(loc="lower left")
    fig.tight_layout()
    path = out / "minnesota_uncertainty.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


def _fmt(value: Any, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)
