"""``reports/estimators/``: the distributed estimators compared (``relest-opt estimators``).

For every estimator and network: iterations to relative error 1e-8 against the centralized
solution (``sparse-direct``), the error being ``max_i |x_i - x*_i|`` after removing each
vector's mean, over ``max_i |x*_i - mean x*|``; the measured rate (least-squares slope of
``log error`` while it falls from 1e-4 to 1e-12) against the rate predicted from the spectrum;
and the gauge offset left in the raw estimate (what the minimum-norm variant removes). Then
error against messages for gossip and for lossy links (packet loss 0, 25% and 50%), and the
weighted (heterogeneous noise) case. Seeded; every number from the public solvers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

import relest_opt as ro
from relest_opt.bench.environment import describe_machine, machine_info
from relest_opt.kit.consensus import SYNCHRONOUS_SCHEMES
from relest_opt.reports.common import file_name, pyplot, write_readme
from relest_opt.reports.paper import FIXED, RANDOM

TARGET = 1e-8
WINDOW = (1e-4, 1e-12)
MAX_STEPS = 200_000
MAX_STATES = 2000
NON_CONVERGENT_STEPS = 5000
GOSSIP_MAX_TICKS = 2_000_000


@dataclass(frozen=True)
class Result:
    network: str
    estimator: str
    iterations: int | None
    predicted_rate: float | None
    measured_rate: float | None
    raw_offset: float
    status: str


def networks() -> dict[str, nx.Graph]:
    """The paper's 36-node networks (seed 0 for the random ones) and three larger cases."""
    nets = {name: make(0) for name, make in {**FIXED, **RANDOM}.items()}
    nets["ring(100)"] = ro.topologies.ring(100)
    nets["RGG(1000, 0.06)"] = ro.topologies.geometric(1000, 0.06, seed=0)
    nets["grid(100x100)"] = ro.topologies.grid(100, 100)
    return nets


def relative_errors(states: np.ndarray, x_star: np.ndarray) -> np.ndarray:
    """The report's error of each row of ``states`` (common gauge, relative to x*'s spread)."""
    centered = x_star - x_star.mean()
    diff = states - states.mean(axis=1, keepdims=True) - centered
    return np.max(np.abs(diff), axis=1) / np.max(np.abs(centered))


def measured_rate(errors: np.ndarray, steps: np.ndarray) -> float | None:
    """Per-step rate from the slope of ``log error`` between the window's two levels."""
    hi, lo = WINDOW
    inside = (errors <= hi) & (errors >= lo)
    if inside.sum() < 3:
        return None
    slope = np.polyfit(steps[inside], np.log(errors[inside]), 1)[0]
    return float(math.exp(slope))


def run_synchronous(problem: ro.Problem, name: str, x_star: np.ndarray, **options: Any) -> Any:
    """Run a scheme until error 1e-12 (or its budget) and return its errors per checked step."""
    predicted = _predicted(problem, name)
    budget = NON_CONVERGENT_STEPS  # enough to show a scheme that cannot converge
    if predicted is not None and predicted < 1:
        budget = min(MAX_STEPS, int(1.5 * math.log(1e-13) / math.log(predicted)) + 200)
    every = max(1, budget // MAX_STATES)  # at most MAX_STATES states kept
    sol = ro.solve(
        problem,
        name,
        max_iter=budget,
        tol=1e-14,
        record_states=True,
        check_every=every,
        **options,
    )
    errors = relative_errors(sol.trace.states, x_star)
    steps = np.arange(errors.size) * every
    steps[-1] = min(steps[-1], sol.iterations)
    return sol, errors, steps


def _predicted(problem: ro.Problem, name: str) -> float | None:
    """The rate the scheme itself predicts (its ``info``), from a zero-step run."""
    return ro.solve(problem, name, max_iter=0).info.get("predicted_rate")


def iteration_table(log: Callable[[str], None]) -> list[Result]:
    results = []
    for label, graph in networks().items():
        log(f"estimators: {label}")
        problem = ro.Problem.simulate(graph, seed=0)
        x_star = ro.solve(problem, "sparse-direct").x
        for name in SYNCHRONOUS_SCHEMES:
            sol, errors, steps = run_synchronous(problem, name, x_star)
            reached = np.flatnonzero(errors <= TARGET)
            results.append(
                Result(
                    network=label,
                    estimator=name,
                    iterations=int(steps[reached[0]]) if reached.size else None,
                    predicted_rate=_predicted(problem, name),
                    measured_rate=measured_rate(errors, steps),
                    raw_offset=float(abs(sol.x.mean() - x_star.mean())),
                    status=str(sol.status),
                )
            )
        if problem.n <= 100:
            results.append(_gossip_result(label, problem, x_star))
    return results


def _gossip_result(label: str, problem: ro.Problem, x_star: np.ndarray) -> Result:
    sol = ro.solve(problem, "gossip", tol=1e-14, max_iter=GOSSIP_MAX_TICKS, record_states=True)
    errors = relative_errors(sol.trace.states, x_star)
    reached = np.flatnonzero(errors <= TARGET)
    ticks = np.arange(errors.size) * sol.trace.every
    rounds = None if not reached.size else math.ceil(ticks[reached[0]] / problem.n)
    return Result(
        label,
        "gossip (rounds of n ticks)",
        rounds,
        None,
        None,
        float(abs(sol.x.mean() - x_star.mean())),
        str(sol.status),
    )


# ---------------------------------------------------------------------- messages
def message_curves(
    log: Callable[[str], None],
) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray, str]]]:
    """Error against messages sent on C36(1,2) and ring(100): gossip and lossy links."""
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray, str]]] = {}
    for label, graph in (
        ("C36(1,2)", FIXED["C36(1,2)"](0)),
        ("ring(100)", ro.topologies.ring(100)),
    ):
        log(f"messages: {label}")
        problem = ro.Problem.simulate(graph, seed=0)
        x_star = ro.solve(problem, "sparse-direct").x
        per_step = 2 * problem.m
        lines: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
        for scheme in ("lossy-sigma-eta", "lossy-heavy-ball", "lossy-chebyshev"):
            for loss in (0.0, 0.25, 0.5):
                sol = ro.solve(
                    problem,
                    scheme,
                    loss=loss,
                    max_iter=60_000,
                    tol=1e-12,
                    record_states=True,
                    check_every=1,
                )
                errors = relative_errors(sol.trace.states, x_star)
                messages = np.arange(errors.size) * per_step
                lines[f"{scheme} loss={loss:g}"] = (messages, errors, str(sol.status))
        for scheme in ("gossip", "gossip-edge"):
            sol = ro.solve(
                problem,
                scheme,
                max_iter=GOSSIP_MAX_TICKS if scheme == "gossip" else 400_000,
                tol=1e-12,
                record_states=True,
                check_every=problem.n,
            )
            errors = relative_errors(sol.trace.states, x_star)
            messages = np.array(sol.info["messages_at_checks"])
            lines[scheme] = (messages, errors, str(sol.status))
        curves[label] = lines
    return curves


# ---------------------------------------------------------------------- weighted
def weighted_case(seed: int = 0) -> tuple[list[list[Any]], dict[str, float]]:
    """Heterogeneous noise with known variances: every scheme against the weighted optimum."""
    graph = FIXED["C36(1,2)"](0)
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-1, 1, graph.number_of_nodes())
    measurements, weights = {}, {}
    for i, j in graph.edges:
        for a, b in ((i, j), (j, i)):
            sd = rng.uniform(0.01, 0.3)
            measurements[a, b] = truth[b] - truth[a] + rng.normal(0, sd)
            weights[a, b] = 1.0 / sd**2
    weighted = ro.Problem.from_measurements(graph, measurements, weights)
    plain = ro.Problem.from_measurements(graph, measurements)
    x_w = ro.solve(weighted, "sparse-direct").x
    x_u = ro.solve(plain, "sparse-direct").x
    rows = []
    for name in (*SYNCHRONOUS_SCHEMES, "gossip", "lossy-sigma-eta"):
        extra: dict[str, Any] = {"loss": 0.5} if name.startswith("lossy") else {}
        sol = ro.solve(
            weighted, name, tol=1e-10, max_iter=10**6 if name == "gossip" else 50_000, **extra
        )
        check = ro.agreement(weighted, x_w, sol)
        rows.append(
            [
                name + (" (loss 0.5)" if extra else ""),
                str(sol.status),
                sol.iterations,
                check.max_abs_diff,
                check.agree,
            ]
        )
    centered = truth - truth.mean()
    rms = {
        "weighted": float(np.sqrt(np.mean((x_w - x_w.mean() - centered) ** 2))),
        "unweighted": float(np.sqrt(np.mean((x_u - x_u.mean() - centered) ** 2))),
    }
    return rows, rms


# ---------------------------------------------------------------------- the report
def write(out: Path, log: Callable[[str], None] = lambda _: None) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    results = iteration_table(log)
    curves = message_curves(log)
    weighted_rows, rms = weighted_case()
    figures = [_rate_figure(results, out), *_message_figures(curves, out)]
    lines = [
        "# Distributed estimators beyond Sigma_eta",
        "",
        "Generated by `relest-opt estimators`; do not edit by hand. Seed 0 for every problem "
        "and random graph. Machine: " + describe_machine(machine_info()) + ".",
        "",
        "Error = max |x - x*| after removing each vector's mean, relative to the spread of x* "
        "(`sparse-direct`). Iterations: first checked step with error <= 1e-8 (runs keep at "
        "most 2000 states, so long runs are checked every k-th step, k = budget / 2000). "
        "Measured rate: slope of log error while it falls from 1e-4 to 1e-12; predicted: "
        "from l_1 and l_max (relest_opt.acceleration). Raw offset: |mean(x) - mean(x*)| "
        "of the estimate as returned (0 for the minimum-norm variant; d^T x* / 1^T d for "
        "the others). Status: the run's own, which asks for residual 1e-14 so that the rate "
        "can be measured below 1e-8; `not_converged` means its budget (1.5 x the predicted "
        "steps to 1e-13, or 5000 steps for a scheme predicted not to converge) ended first.",
        "",
        *_findings(results),
        *_loss_findings(curves),
        "",
        "## Iterations to error 1e-8",
        "",
        "| network | estimator | iterations | predicted rate | measured rate | raw offset "
        "| status |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r.network} | `{r.estimator}` | {_fmt(r.iterations)} | {_fmt(r.predicted_rate)} | "
            f"{_fmt(r.measured_rate)} | {r.raw_offset:.2e} | {r.status} |"
        )
    lines += ["", "## Error against messages: gossip and lossy links", ""]
    lines += [
        "Synchronous schemes send 2m messages per step whether or not they arrive; an agent "
        "that misses a packet reuses the last value it received. Last error reached:",
        "",
        "| network | run | messages | final error | status |",
        "|---|---|---|---|---|",
    ]
    for label, lines_ in curves.items():
        for run, (messages, errors, status) in lines_.items():
            lines.append(
                f"| {label} | `{run}` | {int(messages[-1])} | {errors[-1]:.2e} | {status} |"
            )
    lines += [
        "",
        "## Weighted estimation (heterogeneous noise, known variances)",
        "",
        "C36(1,2), each direction with its own noise sd drawn from U(0.01, 0.3) and weight "
        "1/sd^2. Every scheme against the weighted least-squares solution:",
        "",
        "| estimator | status | iterations | max abs diff | agrees |",
        "|---|---|---|---|---|",
        *(
            f"| `{r[0]}` | {r[1]} | {r[2]} | {r[3]:.2e} | {'yes' if r[4] else 'no'} |"
            for r in weighted_rows
        ),
        "",
        f"RMS error against the true states (common gauge): weighted {rms['weighted']:.4f}, "
        f"unweighted {rms['unweighted']:.4f}.",
        "",
    ]
    return write_readme(out, lines, figures)


def _findings(results: Sequence[Result]) -> list[str]:
    by = {(r.network, r.estimator): r for r in results}
    lines = ["## Findings", ""]
    for network in ("ring(100)", "C36(1,2)"):
        base = by[network, "sigma-eta"].iterations
        for name in ("heavy-ball", "chebyshev"):
            r = by[network, name]
            if base and r.iterations:
                gap = abs(r.measured_rate - r.predicted_rate) / r.predicted_rate
                lines.append(
                    f"- {network}: `{name}` {r.iterations} iterations against Sigma_eta*'s "
                    f"{base} ({base / r.iterations:.1f}x fewer); measured rate "
                    f"{r.measured_rate:.4f} vs predicted {r.predicted_rate:.4f} "
                    f"({100 * gap:.1f}% apart)."
                )
    return lines


def _loss_findings(curves: Mapping[str, Mapping[str, Any]]) -> list[str]:
    lines = []
    any_bad = False
    for label, runs in curves.items():
        at_half = {run.split()[0]: status for run, (_, _, status) in runs.items() if "0.5" in run}
        good = sorted(k for k, v in at_half.items() if v == "converged")
        bad = sorted(k for k, v in at_half.items() if v != "converged")
        text = f"- {label}, 50% packet loss: converged: {', '.join(good) or 'none'}"
        if bad:
            any_bad = True
            text += f"; did not: {', '.join(f'{k} ({at_half[k]})' for k in bad)}"
        lines.append(text + ".")
    lines.append(
        "- Heavy ball's optimal parameters put a double root on the extreme eigenvalues, so "
        "its error falls like t r^t: over a short run the measured rate sits a little above "
        "r (most on the small, fast graphs); Chebyshev has no such factor."
    )
    plain_ok = all(runs["lossy-sigma-eta loss=0.5"][2] == "converged" for runs in curves.values())
    if any_bad and plain_ok:
        lines.append(
            "- Momentum schemes tuned for exact exchanges can diverge with stale values; "
            "Sigma_eta (no memory) converged at the same loss on every network here."
        )
    return lines


def _rate_figure(results: Sequence[Result], out: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    for name in SYNCHRONOUS_SCHEMES:
        pts = [
            (r.predicted_rate, r.measured_rate)
            for r in results
            if r.estimator == name and r.measured_rate and r.predicted_rate
        ]
        if pts:
            ax.scatter(*zip(*pts, strict=True), label=name, s=18)
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
    ax.set_xlabel("predicted rate")
    ax.set_ylabel("measured rate")
    ax.set_title("measured against predicted rate, every network")
    ax.legend(fontsize=7)
    path = out / "rates_measured_vs_predicted.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


CLIP = 1e2  # relative errors above are drawn at the top edge, marked x where they cross
LINESTYLES = ("-", "--", "-.", ":")


def _message_figures(curves: Mapping[str, Mapping[str, Any]], out: Path) -> list[Path]:
    plt = pyplot()
    paths = []
    for label, lines in curves.items():
        fig, ax = plt.subplots(figsize=(8, 5))
        colours = plt.get_cmap("tab10").colors
        for k, (run, (messages, errors, _)) in enumerate(lines.items()):
            keep = (messages > 0) & (errors > 0)
            x, y = messages[keep], errors[keep]
            over = y > CLIP  # a diverging run is clipped at CLIP and marked, so the others
            name = f"{run} (diverged: clipped)" if over.any() else run  # keep their scale
            style = {"color": colours[k % len(colours)], "lw": 1, "ls": LINESTYLES[k % 4]}
            ax.loglog(x, np.minimum(y, CLIP), label=name, **style)
            if over.any():
                first = int(np.argmax(over))
                ax.plot(x[first], CLIP, marker="x", ms=9, mew=2, color=style["color"])
        ax.set_ylim(top=CLIP * 2)
        ax.set_xlabel("messages sent")
        ax.set_ylabel("relative error (common gauge)")
        ax.set_title(f"{label}: error against messages")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        path = out / f"messages_{file_name(label)}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4f}"
    return str(value)
