"""A run's times and the one interval every report shows with a median of them.

A record keeps each repeat's build and solve seconds (:func:`repeat_times`; the gate reads
the same). Where a report shows a median time over a cell's seeds and repeats it pools the
repeats of every seed's run and shows the median with a distribution-free confidence
interval from order statistics (:func:`median_interval`): for ``n`` values sorted
``x(1) <= ... <= x(n)``, the pair ``[x(j), x(n+1-j)]`` covers the true median with
probability ``P(j <= B <= n-j)``, ``B ~ Binomial(n, 1/2)``, whatever the distribution of the
times (continuous, the values independent draws of it); ``j`` is the largest rank whose
coverage is still at least :data:`CONFIDENCE`, so the interval is the narrowest symmetric
one of that confidence (Conover, *Practical Nonparametric Statistics*, 3rd ed., 1999, sec.
3.2). A 95% interval needs at least 6 values (``[x(1), x(6)]`` covers 62/64 = 96.9%; five
values give 30/32 = 93.75% at most): with fewer there is no interval, and a report says so.

Pooling treats a cell's seeds and repeats as draws of one distribution: a seed's repeats are
closer to each other than to another seed's, so the interval says how well the median of
this cell's runs is known, not how a new seed would time.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from relest_opt.core.record import Record

CONFIDENCE = 0.95


def repeat_times(record: Record) -> list[float] | None:
    """Each repeat's build + solve seconds (one value where only the medians were kept;
    None where the run has no time)."""
    builds, solves = record.build_times, record.solve_times
    if builds and solves and len(builds) == len(solves):
        return [float(b + s) for b, s in zip(builds, solves, strict=True)]
    if record.build_time is None or record.solve_time is None:
        return None
    return [float(record.build_time + record.solve_time)]


def coverage(n: int, rank: int) -> float:
    """The probability that ``[x(rank), x(n+1-rank)]`` of ``n`` independent draws covers
    their distribution's median: ``P(rank <= B <= n-rank)``, ``B ~ Binomial(n, 1/2)``."""
    return sum(math.comb(n, i) for i in range(rank, n - rank + 1)) / 2**n


def median_rank(n: int, confidence: float = CONFIDENCE) -> int | None:
    """The largest ``j`` with ``coverage(n, j) >= confidence``, or None when even
    ``[x(1), x(n)]`` falls short (too few values)."""
    best = None
    for rank in range(1, (n + 1) // 2 + 1):
        if coverage(n, rank) < confidence:
            break
        best = rank
    return best


@dataclass(frozen=True)
class Interval:
    """A median of ``count`` values and its confidence interval (module text); ``low`` and
    ``high`` are None where the values are too few for one."""

    median: float
    low: float | None
    high: float | None
    count: int
    coverage: float | None  # the exact coverage of [low, high], at least CONFIDENCE
    seeds: int = 0  # what the values were pooled over (0: not said)
    repeats: int = 0  # values per run, where every run has as many (0: mixed or not said)

    def text(self, digits: int = 3, scale: float = 1.0) -> str:
        """``0.0123 [0.0119, 0.0131]``, or the median alone where there is no interval."""
        median = f"{self.median * scale:.{digits}g}"
        if self.low is None or self.high is None:
            return median
        return f"{median} [{self.low * scale:.{digits}g}, {self.high * scale:.{digits}g}]"

    def over(self) -> str:
        """What the values are: ``9 values (3 seeds x 3 repeats)``."""
        runs = f"{self.seeds} seed{'s' * (self.seeds != 1)}" if self.seeds else ""
        if runs and self.repeats:
            runs += f" x {self.repeats} repeat{'s' * (self.repeats != 1)}"
        return f"{self.count} value{'s' * (self.count != 1)}" + (f" ({runs})" if runs else "")


def median_interval(values: Iterable[float], confidence: float = CONFIDENCE) -> Interval:
    """The median of ``values`` and its distribution-free interval (module text)."""
    data = sorted(float(v) for v in values)
    if not data:
        raise ValueError("no values to take the median of")
    rank = median_rank(len(data), confidence)
    if rank is None:
        return Interval(statistics.median(data), None, None, len(data), None)
    return Interval(
        statistics.median(data),
        data[rank - 1],
        data[len(data) - rank],
        len(data),
        coverage(len(data), rank),
    )


def pooled(runs: Sequence[Record], confidence: float = CONFIDENCE) -> Interval | None:
    """The interval of the repeats of every run in ``runs`` pooled (their seeds and
    repeats; module text), or None where no run has a time."""
    timed = [(r, t) for r in runs if (t := repeat_times(r))]
    if not timed:
        return None
    found = median_interval((v for _, t in timed for v in t), confidence)
    counts = {len(t) for _, t in timed}
    seeds = len({(r.graph, r.seed) for r, _ in timed})
    return Interval(
        found.median,
        found.low,
        found.high,
        found.count,
        found.coverage,
        seeds=seeds if seeds == len(timed) else 0,  # one run per seed, or not said
        repeats=counts.pop() if len(counts) == 1 else 0,
    )


def fewest_values(confidence: float = CONFIDENCE) -> int:
    """The fewest values that have an interval at ``confidence`` (6 at 95%)."""
    n = 1
    while median_rank(n, confidence) is None:
        n += 1
    return n
