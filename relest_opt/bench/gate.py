"""The regression gate: a sweep's runs against a baseline store of the same sweep.

``relest-opt bench SWEEP --store new.sqlite --compare baseline.sqlite`` runs the sweep, then
pairs every run with the baseline's run of the same key (same graph, seed, solver and
options) and fails (exit status 1) when one is

- **less accurate**: it succeeded in the baseline (converged and agreed with the reference)
  and does not now, or its residual grew more than ``RESIDUAL_GROWTH`` times above the
  larger of the baseline's and a thousandth of its tolerance (round-off below that moves
  between builds);
- **slower**: its build + solve time over the baseline's exceeds ``slower`` (default 1.5)
  *relative to the sweep as a whole*: each ratio is divided by the median ratio of all
  paired runs, so a machine that is uniformly faster or slower (another CPU, a loaded CI
  host) moves no verdict, while one solver that got slower beside the others does. Runs
  whose times are both below ``FLOOR`` seconds are not timed against each other (timer and
  process noise dominate there). ``absolute=True`` skips the normalisation (same machine,
  quiet, pinned threads).

pytest-benchmark's own gate covers ``benchmarks/``: save a baseline with ``pytest
benchmarks/ --benchmark-autosave`` and compare with ``--benchmark-compare
--benchmark-compare-fail=median:25%`` (README, "Benchmarks").
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field

from relest_opt.core.record import Record

SLOWER = 1.5
FLOOR = 0.01  # seconds
RESIDUAL_GROWTH = 10.0


@dataclass(frozen=True)
class Pairing:
    key: str
    label: str
    graph: str
    baseline_time: float | None
    time: float | None
    ratio: float | None  # normalised, when timed
    baseline_status: str
    status: str
    verdict: str  # "ok", "slower", "less accurate", "new", "not timed"


@dataclass(frozen=True)
class Gate:
    pairings: list[Pairing] = field(default_factory=list)
    scale: float = 1.0  # the median raw time ratio the ratios were divided by
    slower: float = SLOWER

    @property
    def regressions(self) -> list[Pairing]:
        return [p for p in self.pairings if p.verdict in ("slower", "less accurate")]

    @property
    def passed(self) -> bool:
        return not self.regressions


def _time(record: Record) -> float | None:
    if record.build_time is None or record.solve_time is None:
        return None
    return float(record.build_time + record.solve_time)


def compare(
    current: Sequence[Record],
    baseline: Sequence[Record],
    *,
    slower: float = SLOWER,
    absolute: bool = False,
) -> Gate:
    """The gate's verdict on ``current`` against ``baseline`` (module text)."""
    if not slower > 1.0:
        from relest_opt.core.errors import InvalidOption

        raise InvalidOption(f"the slowdown factor must be > 1, got {slower!r}")
    before = {r.key: r for r in baseline if r.key}
    pairs = [(r, before.get(r.key)) for r in current if r.key]
    raw = {}
    for new, old in pairs:
        if old is None or not (new.success and old.success):
            continue
        t_new, t_old = _time(new), _time(old)
        if t_new is None or t_old is None or max(t_new, t_old) < FLOOR:
            continue
        raw[new.key] = max(t_new, FLOOR) / max(t_old, FLOOR)
    scale = 1.0 if absolute or not raw else statistics.median(raw.values())
    pairings = []
    for new, old in pairs:
        if old is None:
            verdict, ratio = "new", None
        else:
            ratio = raw[new.key] / scale if new.key in raw else None
            verdict = _verdict(new, old, ratio, slower)
        pairings.append(
            Pairing(
                key=new.key or "",
                label=new.label,
                graph=new.graph,
                baseline_time=None if old is None else _time(old),
                time=_time(new),
                ratio=ratio,
                baseline_status=str(old.status) if old is not None else "",
                status=str(new.status),
                verdict=verdict,
            )
        )
    return Gate(pairings=pairings, scale=scale, slower=slower)


def _verdict(new: Record, old: Record, ratio: float | None, slower: float) -> str:
    if old.success and not new.success:
        return "less accurate"
    if old.success and new.residual is not None and old.residual is not None:
        floor = max(old.residual, (new.residual_tol or 0.0) / 1000.0)
        if math.isfinite(new.residual) and new.residual > RESIDUAL_GROWTH * floor:
            return "less accurate"
    if ratio is None:
        return "not timed" if old.success else "ok"
    return "slower" if ratio > slower else "ok"
