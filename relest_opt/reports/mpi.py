"""``reports/mpi/``: what a step of a distributed scheme costs over MPI processes, what a rank
holds, the largest problem solved and certified here, and a model that extrapolates the step
and the memory to clusters (``relest-opt mpi-report``).

The runs come from the sweep definition ``mpi`` (``benchmarks/sweeps/mpi.toml``), run by the
one sweep engine into a results store; :func:`write` renders their records. Measured (the
measurement ``mpi-step``: each run starts ``mpiexec -n P relest-opt mpi`` itself, BLAS and
OpenMP pinned to one thread; every rank generates only its block of the problem,
``parallel.parts``): ``sigma-eta`` at ``eta = 0.5`` for a fixed 300 steps on 2-D grids of
10^4 to 10^7 nodes with P = 1, 2 and 4 (wall time per step, messages and bytes per step per
rank, every rank's peak memory); ``cg`` solved to its tolerance and certified over the ranks
(``parallel.certify``), every rank writing its part of the estimate, at 10^5 and 10^6 nodes on
P = 1, 2, 4 and on a 4000 x 4000 grid over 4 ranks; and MPI's latency and bandwidth between two
ranks (``mpi-pingpong``, :mod:`relest_opt.parallel.pingpong`).

Model of one step on P ranks of a 2-D grid of n nodes cut into P square blocks::

    t(n, P) = t0 + c nnz / P + m (latency + 8 h / bandwidth),   h = sqrt(n / P), m = 4,

``nnz = 5 n`` the nonzeros of the step's matrix, ``t0`` (the interpreter's fixed cost of a
step) and ``c`` (seconds per nonzero) fitted on the P = 1 runs (least squares of the relative
errors), ``h`` the halo states per neighbour, ``m`` the neighbours; the allreduce of the
stopping test (every 25 steps from 5 x 10^4 nodes) adds ``log2 P`` latencies per check. On
this machine the contiguous partition cuts the grid into P strips (``sqrt(n)`` states to each
of up to 2 neighbours), and P ranks above its cores share them (the compute term times
P / cores); the model is checked against those runs before it is extrapolated.

Memory of a rank: ``peak(n, P) = C + S(n) / P``, ``C`` what every rank holds whatever the
problem (the interpreter, numpy, scipy, mpi4py and the package: the one-rank peak at the
smallest n), ``S(n)`` the problem's own memory (the one-rank peak less ``C``); a rank's share
is ``S / P``, and a replicated term (anything every rank holds that grows with n) shows as a
rank's ``peak - C`` above its share.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from relest_opt.core.record import Record
from relest_opt.reports.common import describe_machines, provenance, pyplot, write_readme

SWEEP = "mpi"
NETWORK = {"latency_s": 2e-6, "seconds_per_mib": 1e-4}  # assumed: an InfiniBand-class fabric
KEYS = ("n", "ranks", "solver", "steps", "seconds_per_step", "messages_per_step")
KEYS += ("bytes_per_step", "edge_cut", "set_up_s", "peak_mib", "peak_mib_per_rank", "status")
KEYS += ("residual", "error_bound", "bound_steps", "solve_s", "output_mib")
CLUSTERS = ((1e8, 100), (1e8, 1000), (1e8, 10000), (1e9, 1000), (1e9, 10000), (1e9, 100000))
CLUSTERS += ((1e10, 10000), (1e10, 100000))


def measured(records: Sequence[Record]) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """The ping-pong constants and one row per (solver, n, P) run, by solver, n then P."""
    link = next((r.info for r in records if r.info.get("measure") == "mpi-pingpong"), None)
    steps = [r.info for r in records if r.info.get("measure") == "mpi-step"]
    if link is None or not any(i.get("solver") == "sigma-eta" for i in steps):
        raise ValueError(
            f"the report needs the ping-pong and the mpi-step runs of the sweep {SWEEP!r} "
            "(relest-opt mpi-report)"
        )
    rows = sorted(
        (
            {**{k: r.info.get(k) for k in KEYS}, "wall_s": r.wall_time}
            for r in records
            if r.info.get("measure") == "mpi-step"
        ),
        key=lambda r: (r["solver"] != "sigma-eta", r["n"], r["ranks"]),
    )
    return {k: link[k] for k in ("latency_s", "seconds_per_mib")}, rows


def model(
    fit: tuple[float, float],
    link: dict[str, float],
    n: float,
    ranks: int,
    strips: bool = False,
    cores: int | None = None,
) -> float:
    """Seconds per step of the module's model (``strips``: the contiguous cut into P strips
    of this machine's runs; ``cores``: ranks above it share the cores)."""
    if strips:
        halo, neighbours = math.sqrt(n), min(ranks - 1, 2)
    else:
        halo, neighbours = math.sqrt(n / ranks), 4 if ranks > 1 else 0
    exchange = link["latency_s"] + 8 * halo / 2**20 * link["seconds_per_mib"]
    check = math.log2(ranks) * link["latency_s"] / 25 if ranks > 1 else 0.0
    t0, c = fit
    shared = ranks / cores if cores and ranks > cores else 1.0
    return (t0 + c * 5 * n / ranks) * shared + neighbours * exchange + check


def write(out: Path, records: Sequence[Record], command: str) -> list[Path]:
    """Write ``README.md`` and the figures under ``out`` from the records of the sweep
    ``mpi``; return the paths written."""
    import numpy as np

    pyplot()  # the file-only backend, before any figure
    out.mkdir(parents=True, exist_ok=True)
    link, rows = measured(records)
    cores = min((r.machine or {}).get("cpus") or 10**6 for r in records)
    steps = [r for r in rows if r["solver"] == "sigma-eta"]
    solves = [r for r in rows if r["solver"] != "sigma-eta"]
    singles = [r for r in steps if r["ranks"] == 1]
    times = np.array([r["seconds_per_step"] for r in singles])
    design = np.array([[1.0, 5.0 * r["n"]] for r in singles]) / times[:, None]
    t0, c = np.linalg.lstsq(design, np.ones(times.size))[0]  # relative errors: every size counts
    fit = (float(max(t0, 0.0)), float(c))
    lines = [
        "# Distributed schemes over MPI: cost per step, memory per rank, a model for clusters",
        "",
        f"Generated by `{command}`; do not edit by hand. {len(records)} runs of the sweep "
        f"`{SWEEP}`, each its own process starting its own `mpiexec`.",
        "",
        f"- machines: {describe_machines(records)}",
        *provenance(records),
        "- every rank pinned to one BLAS/OpenMP thread (the measurement sets it for mpiexec)",
        "",
        "Every rank generates only its block of the graph and the measurements that touch it "
        "(`parallel.parts`: its edges with their places in the global order, so the noise "
        "is `Problem.simulate`'s), builds only its rows of the matrices, checks the "
        "structure and computes the error bound by a breadth-first search over the ranks "
        "(`parallel.search`, `parallel.certify`), and writes only its part of the estimate; "
        "no rank holds the whole graph. Peak memory is a rank's resident peak at the end of "
        f"the run, check included. This machine has {cores} cores: runs on more ranks share "
        "them (their memory is what they are there for, their time is not a speed-up).",
        "",
        *_steps(steps, fit, link, cores),
        "",
        *_memory(rows),
        "",
        *_solves(solves, steps, fit, link, cores),
        "",
        *_clusters(fit, rows),
    ]
    figures = [_time_figure(steps, fit, link, cores, out), _memory_figure(rows, out)]
    lines.append("")
    return write_readme(out, lines, figures)


def _steps(
    steps: list[dict[str, Any]], fit: tuple[float, float], link: dict[str, float], cores: int
) -> list[str]:
    """The step's cost: one row per (n, P), measured beside the model, and the speed-ups."""
    lines = [
        "## A step's cost",
        "",
        f"`sigma-eta` (eta = 0.5) for a fixed {steps[0]['steps']} steps on 2-D grids, "
        "contiguous partition. Ping-pong between two ranks: "
        f"latency {link['latency_s'] * 1e6:.2f} us, {link['seconds_per_mib'] * 1e3:.3f} ms per "
        "MiB (shared memory).",
        "",
        "| n | ranks | s per step | model | messages per step per rank | bytes per step per rank "
        "| edge cut | set-up s | peak MiB, largest rank |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in steps:
        predicted = model(fit, link, r["n"], r["ranks"], strips=True, cores=cores)
        lines.append(
            f"| {r['n']} | {r['ranks']} | {r['seconds_per_step']:.2e} | {predicted:.2e} | "
            f"{r['messages_per_step']:.2f} | {r['bytes_per_step']:.0f} | {r['edge_cut']} | "
            f"{r['set_up_s']:.2f} | {r['peak_mib']:.0f} |"
        )
    ratios = [
        r["seconds_per_step"] / model(fit, link, r["n"], r["ranks"], True, cores) for r in steps
    ]
    speedups = [
        (a["n"], a["seconds_per_step"] / b["seconds_per_step"])
        for a in steps
        if a["ranks"] == 1
        for b in steps
        if b["ranks"] == 2 and b["n"] == a["n"]
    ]
    return [
        *lines,
        "",
        f"Fitted: t0 = {fit[0] * 1e6:.0f} us per step, c = {fit[1] * 1e9:.2f} ns per nonzero "
        f"per step; measured / model from {min(ratios):.2f} to {max(ratios):.2f} (the cost per "
        "nonzero grows with n as the vectors leave the caches, which two constants do not "
        "hold: read the extrapolation as an order of magnitude). Speed-up with 2 ranks: "
        + ", ".join(f"{s:.2f}x at n = {n}" for n, s in speedups)
        + ".",
    ]


def shares(rows: list[dict[str, Any]]) -> dict[tuple[str, int], dict[str, Any]]:
    """Per (solver, n) with a one-rank run: ``C`` (the one-rank peak at the smallest n of
    any solver), ``S`` (the one-rank peak less ``C``) and per P the largest rank's
    ``(peak - C) / (S / P)``: 1 where a rank holds its share and nothing more."""
    ones = [r for r in rows if r["ranks"] == 1]
    constant = memory_constant(rows)
    out: dict[tuple[str, int], dict[str, Any]] = {}
    for one in ones:
        whole = one["peak_mib"] - constant
        ratio = {
            r["ranks"]: (max(r["peak_mib_per_rank"]) - constant) / (whole / r["ranks"])
            for r in rows
            if r["solver"] == one["solver"] and r["n"] == one["n"] and whole > 0
        }
        out[(one["solver"], one["n"])] = {"C": constant, "S": whole, "ratio": ratio}
    return out


def _memory(rows: list[dict[str, Any]]) -> list[str]:
    """What a rank holds against P and n: the largest rank's peak, and its share."""
    split = shares(rows)
    counts = sorted({r["ranks"] for r in rows})
    lines = [
        "## What a rank holds",
        "",
        "The largest rank's peak (MiB) against the ranks P, and in brackets that rank's "
        "`(peak - C) / (S / P)`: its memory beyond the constant C over its share of the "
        "problem's S (1.00: the rank holds its share and nothing more; a term every rank "
        "held whole would push it towards P).",
        "",
        "| solver | n | S MiB | B per node | " + " | ".join(f"P = {p}" for p in counts) + " |",
        "|---|---|---|---|" + "---|" * len(counts),
    ]
    by_key = {(r["solver"], r["n"], r["ranks"]): r for r in rows}
    for (solver, n), s in split.items():
        cells = []
        for p in counts:
            r = by_key.get((solver, n, p))
            ratio = s["ratio"].get(p)
            cells.append(
                "-" if r is None else f"{r['peak_mib']:.0f} ({ratio:.2f})" if ratio else
                f"{r['peak_mib']:.0f}"
            )  # fmt: skip
        lines.append(
            f"| {solver} | {n} | {s['S']:.0f} | {s['S'] * 2**20 / n:.0f} | "
            + " | ".join(cells)
            + " |"
        )
    worst = max(
        (
            (ratio, solver, n, p)
            for (solver, n), s in split.items()
            if s["S"] > 4 * s["C"]  # where the problem, not the interpreter, is the memory
            for p, ratio in s["ratio"].items()
            if p > 1
        ),
        default=None,
    )
    constant = memory_constant(rows)
    summary = (
        "no run's problem is 4 C or more"
        if worst is None
        else f"where the problem is the memory (S above 4 C), the largest rank holds at most "
        f"{worst[0]:.2f}x its share beyond C ({worst[1]} on {worst[3]} ranks at n = "
        f"{worst[2]})"
    )
    return [
        *lines,
        "",
        f"C = {constant:.0f} MiB; {summary}. What is above 1 is a rank's halo, its part of "
        "the breadth-first tree, the exchange buffers and the transients of building its "
        "block, none of them the whole graph's.",
    ]


def _solves(
    solves: list[dict[str, Any]],
    steps: list[dict[str, Any]],
    fit: tuple[float, float],
    link: dict[str, float],
    cores: int,
) -> list[str]:
    """The solves to tolerance, certified over the ranks, with their parts written."""
    if not solves:
        return []
    lines = [
        "## Solved and certified over the ranks",
        "",
        "`cg` (Jacobi) to its default tolerance, judged by the core over the ranks: the "
        "status, the certified error bound (the largest node's error over the spread of x*, "
        '`docs/design.md`, "Error bound") and the correction steps it took; every rank '
        "wrote its part of the estimate (`--output`), each checked against the index "
        "(SHA-256, rows) after the run. `s per step` against the model's sigma-eta step "
        "(a cg step adds two reductions and four vector updates).",
        "",
        "| n | ranks | status | iterations | residual | error bound | bound steps | set-up s "
        "| solve s | s per step | model | peak MiB per rank | parts MiB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in solves:
        predicted = model(fit, link, r["n"], r["ranks"], strips=True, cores=cores)
        bound = "-" if r["error_bound"] is None else f"{r['error_bound']:.2e}"
        peaks = ", ".join(f"{p:.0f}" for p in r["peak_mib_per_rank"])
        written = "-" if r["output_mib"] is None else f"{r['output_mib']:.0f}"
        lines.append(
            f"| {r['n']} | {r['ranks']} | {r['status']} | {r['steps']} | {r['residual']:.1e} "
            f"| {bound} | {r['bound_steps']} | {r['set_up_s']:.1f} | {r['solve_s']:.1f} | "
            f"{r['seconds_per_step']:.2e} | {predicted:.2e} | {peaks} | {written} |"
        )
    largest = max(solves, key=lambda r: (r["n"], r["ranks"]))
    ones = [r for r in solves if r["ranks"] == 1 and r["solver"] == largest["solver"]]
    one = max(ones, key=lambda r: r["n"], default=None)  # the whole problem on one rank
    took = [largest["solve_s"], largest["wall_s"] or float("nan")]
    took_text = [f"{t:.0f} s" if t < 120 else f"{t / 60:.0f} minutes" for t in took]
    constant = memory_constant([*steps, *solves])
    per_node = _bytes_per_node(largest, constant)
    fits = 4 * (24 * 2**30 * 0.9 / 4 - constant * 2**20) / per_node
    return [
        *lines,
        "",
        f"The largest solved here: n = {largest['n']} on {largest['ranks']} "
        f"rank{'s' if largest['ranks'] > 1 else ''}, "
        f"{largest['status']}, error bound "
        + ("none" if largest["error_bound"] is None else f"{largest['error_bound']:.1e}")
        + f"; its ranks hold {per_node:.0f} B per node beyond C together"
        + _share_at_one_rank(largest, one, constant)
        + f", so this machine's 24 GiB (90% of it) would hold a grid of about {fits:.1e} "
        "nodes over 4 ranks, memory-wise; time-wise Jacobi cg's iterations grow with the "
        "grid's side (the solve at "
        f"{largest['n']} nodes took {took_text[0]} on {cores} cores, the whole run with its "
        f"set-up, bound and output {took_text[1]}).",
    ]


def _share_at_one_rank(run: dict[str, Any], one: dict[str, Any] | None, constant: float) -> str:
    """The largest rank of ``run`` against its share of the problem at ``one``'s bytes per
    node (the same solver on one rank, holding the whole problem), as text."""
    if one is None:
        return ""
    rate = _bytes_per_node(one, constant)
    share = rate * run["n"] / run["ranks"] / 2**20
    ratio = (max(run["peak_mib_per_rank"]) - constant) / share
    return (
        f" (one rank holding the whole problem at n = {one['n']}: {rate:.0f}; at that rate "
        f"the largest rank holds {ratio:.2f}x its share)"
    )


def memory_constant(rows: list[dict[str, Any]]) -> float:
    """C, what every rank holds whatever the problem: the one-rank peak at the smallest n."""
    return min((r for r in rows if r["ranks"] == 1), key=lambda r: r["n"])["peak_mib"]


def _bytes_per_node(run: dict[str, Any], constant: float) -> float:
    """The bytes per node all of ``run``'s ranks hold together beyond ``constant`` each."""
    return sum(p - constant for p in run["peak_mib_per_rank"]) * 2**20 / run["n"]


def _clusters(fit: tuple[float, float], rows: list[dict[str, Any]]) -> list[str]:
    """The model's step and a rank's memory for 10^8-10^10 nodes on 10^2-10^5 ranks."""
    big = max((r for r in rows if r["solver"] == "sigma-eta" and r["ranks"] == 1),
              key=lambda r: r["n"])  # fmt: skip
    constant = memory_constant(rows)
    per_node = (big["peak_mib"] - constant) * 2**20 / big["n"]
    solved = sorted({(r["n"], r["steps"]) for r in rows if r["solver"] == "cg"})
    iterations = ", ".join(f"{steps} at n = {n}" for n, steps in solved)
    lines = [
        "## Extrapolated to clusters",
        "",
        "The model with this machine's t0 and c and, for the fabric, an assumed "
        f"InfiniBand-class latency {NETWORK['latency_s'] * 1e6:.0f} us and "
        f"{1 / NETWORK['seconds_per_mib']:.0f} MiB/s, one rank per core, on square blocks "
        "(4 neighbours; METIS or a block partition gives them: the contiguous partition's "
        "strips would send sqrt(n) states a neighbour). A rank's memory is C + S / P with "
        f"this machine's C = {constant:.0f} MiB and {per_node:.0f} B per node (sigma-eta "
        f"at n = {big['n']}). Per step; a scheme needs many steps, growing like the "
        "grid's side" + (": Jacobi cg took " + iterations + " here" if iterations else "") + ".",
        "",
        "| n | ranks | nodes per rank | halo states per neighbour | s per step (model) | of which "
        "communication | GiB per rank |",
        "|---|---|---|---|---|---|---|",
    ]
    for n, ranks in CLUSTERS:
        total = model(fit, NETWORK, n, ranks)
        compute = fit[0] + fit[1] * 5 * n / ranks
        memory = (constant * 2**20 + per_node * n / ranks) / 2**30
        lines.append(
            f"| {n:.0e} | {ranks} | {n / ranks:.0e} | {math.sqrt(n / ranks):.0f} | "
            f"{total:.2e} | {(total - compute) / total:.1%} | {memory:.2f} |"
        )
    return lines


def _time_figure(
    steps: list[dict[str, Any]],
    fit: tuple[float, float],
    link: dict[str, float],
    cores: int,
    out: Path,
) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.6))
    styles = {1: ("tab:blue", "o"), 2: ("tab:red", "s"), 4: ("tab:green", "^")}
    for ranks in sorted({r["ranks"] for r in steps}):
        colour, marker = styles.get(ranks, ("tab:gray", "x"))
        name = f"{ranks} rank{'s' if ranks > 1 else ''}"
        points = sorted((r["n"], r["seconds_per_step"]) for r in steps if r["ranks"] == ranks)
        ax.loglog(*zip(*points, strict=True), marker=marker, ls="none", color=colour,
                  label=f"measured, {name}")  # fmt: skip
        grid = [10 ** (k / 10) for k in range(35, 71)]
        ax.loglog(grid, [model(fit, link, n, ranks, True, cores) for n in grid], color=colour,
                  ls="--", label=f"model, {name}")  # fmt: skip
    ax.set_xlabel("nodes n (2-D grid)")
    ax.set_ylabel("seconds per step")
    ax.set_title(f"What does a step cost over MPI? (sigma-eta; {cores} cores)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "time_per_step.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _memory_figure(rows: list[dict[str, Any]], out: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.6))
    split = shares(rows)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
    keys = [key for key in split if key[0] == "sigma-eta"]
    for (solver, n), colour in zip(keys, colours, strict=False):
        s = split[(solver, n)]
        points = sorted((r["ranks"], r["peak_mib"]) for r in rows
                        if r["solver"] == solver and r["n"] == n)  # fmt: skip
        ax.loglog(*zip(*points, strict=True), marker="o", color=colour, label=f"n = {n}")
        ranks = [p for p, _ in points]
        ax.loglog(ranks, [s["C"] + s["S"] / p for p in ranks], color=colour, ls=":")
    ax.set_xlabel("MPI ranks P")
    ax.set_ylabel("peak MiB, largest rank")
    from matplotlib.ticker import NullLocator, ScalarFormatter

    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticks([1, 2, 4], labels=["1", "2", "4"])
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(ScalarFormatter())
    ax.set_title("Does a rank's memory fall as 1/P? (dotted: C + S / P)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, title="sigma-eta, 2-D grid")
    fig.tight_layout()
    path = out / "memory_per_rank.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
