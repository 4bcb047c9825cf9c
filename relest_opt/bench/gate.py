"""The regression gate: a sweep's runs against a baseline store of the same sweep.

``relest-opt bench SWEEP --store new.sqlite --compare baseline.sqlite`` runs the sweep, then
pairs every run with the baseline's run of the same key (same graph, seed, solver and
options) and fails (exit status 1) when one is

- **less accurate**: it succeeded in the baseline (converged and agreed with the reference)
  and does not now, or its residual grew more than ``RESIDUAL_GROWTH`` times above the
  larger of the baseline's and a thousandth of its tolerance (round-off below that moves
  between builds);
- **slower**: its build + solve time over the baseline's exceeds ``slower`` (default 1.5)
  *relative to the sweep as a whole* and *beyond its own noise*: each run's time is the
  fastest of its repeats (the least disturbed; ``timeit``'s rule), each ratio is divided by
  the median ratio of all paired runs, so a machine that is uniformly faster or slower
  (another CPU, a loaded CI host) moves no verdict, and a run over ``slower`` is flagged
  only when its repeats do not overlap the baseline's: even the *lowest* ratio they allow
  (the fastest repeat now over the slowest then, normalised) must exceed 1. Overlapping
  repeats are noise, not a regression (an unchanged tree flagged ``sparse-direct
  grid:100:100`` at 0.0251 s against 0.0399 s, 1.57x, and passed on the next rerun). The
  interval (lowest, highest ratio) is shown. Runs whose
  times are both below ``FLOOR`` seconds are not timed against each other (timer and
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

from relest_opt.bench.intervals import repeat_times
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
    ratio: float | None  # normalised, when timed: fastest repeat now over fastest then
    low: float | None = None  # the lowest and highest ratio the repeats allow, normalised
    high: float | None = None
    baseline_status: str = ""
    status: str = ""
    verdict: str = ""  # "ok", "slower", "less accurate", "new", "not timed"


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
    """Build + solve seconds: the fastest repeat's where the repeats were kept."""
    times = repeat_times(record)
    return None if times is None else min(times)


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
    raw: dict[str, tuple[float, float, float]] = {}  # key: (ratio, lowest, highest)
    for new, old in pairs:
        if old is None or not (new.success and old.success):
            continue
        t_new, t_old = repeat_times(new), repeat_times(old)
        if t_new is None or t_old is None or max(min(t_new), min(t_old)) < FLOOR:
            continue
        now, then = [max(t, FLOOR) for t in t_new], [max(t, FLOOR) for t in t_old]
        raw[new.key] = (min(now) / min(then), min(now) / max(then), max(now) / min(then))
    scale = 1.0 if absolute or not raw else statistics.median(r[0] for r in raw.values())
    pairings = []
    for new, old in pairs:
        ratio = low = high = None
        if old is None:
            verdict = "new"
        else:
            if new.key in raw:
                ratio, low, high = (r / scale for r in raw[new.key])
            verdict = _verdict(new, old, ratio, low, slower)
        pairings.append(
            Pairing(
                key=new.key or "",
                label=new.label,
                graph=new.graph,
                baseline_time=None if old is None else _time(old),
                time=_time(new),
                ratio=ratio,
                low=low,
                high=high,
                baseline_status=str(old.status) if old is not None else "",
                status=str(new.status),
                verdict=verdict,
            )
        )
    return Gate(pairings=pairings, scale=scale, slower=slower)


def _verdict(
    new: Record, old: Record, ratio: float | None, low: float | None, slower: float
) -> str:
    """``ratio``: fastest repeat now over fastest then, normalised; ``low``: the lowest ratio
    the repeats allow (None: not timed)."""
    if old.success and not new.success:
        return "less accurate"
    if old.success and new.residual is not None and old.residual is not None:
        floor = max(old.residual, (new.residual_tol or 0.0) / 1000.0)
        if math.isfinite(new.residual) and new.residual > RESIDUAL_GROWTH * floor:
            return "less accurate"
    if ratio is None or low is None:
        return "not timed" if old.success else "ok"
    return "slower" if ratio > slower and low > 1.0 else "ok"
