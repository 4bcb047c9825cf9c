"""The median's confidence interval every report shows (issue 31, item 7):
``relest_opt.bench.intervals``, against the binomial law, a published table and draws."""

import numpy as np
import pytest
from scipy import stats

from relest_opt.bench.intervals import (
    coverage,
    fewest_values,
    median_interval,
    median_rank,
    pooled,
    repeat_times,
)
from relest_opt.core.record import Record


def test_the_coverage_is_the_binomial_law():
    for n in (1, 2, 5, 6, 9, 20, 51):
        for rank in range(1, (n + 1) // 2 + 1):
            # P(rank <= B <= n - rank), B ~ Binomial(n, 1/2), by scipy
            expected = stats.binom.cdf(n - rank, n, 0.5) - stats.binom.cdf(rank - 1, n, 0.5)
            assert coverage(n, rank) == pytest.approx(expected, rel=1e-12)


def test_the_ranks_are_the_published_ones():
    """Conover (1999), table A3 and the usual tables of the sign test: n = 20 gives
    [x(6), x(15)] at 95.9%; n = 10 gives [x(2), x(9)] at 97.9%; n = 6 [x(1), x(6)] at 96.9%."""
    assert median_rank(20) == 6 and coverage(20, 6) == pytest.approx(0.9586, abs=1e-4)
    assert median_rank(10) == 2 and coverage(10, 2) == pytest.approx(0.9785, abs=1e-4)
    assert median_rank(6) == 1 and coverage(6, 1) == pytest.approx(62 / 64)
    assert median_rank(5) is None and coverage(5, 1) == pytest.approx(30 / 32)
    assert fewest_values() == 6


def test_too_few_values_give_no_interval():
    found = median_interval([3.0, 1.0, 2.0])
    assert (found.median, found.low, found.high, found.count) == (2.0, None, None, 3)
    assert found.text() == "2"
    with pytest.raises(ValueError, match="no values"):
        median_interval([])


def test_the_interval_is_the_order_statistics_and_covers_as_promised():
    values = [0.5, 0.1, 0.9, 0.3, 0.7, 0.2, 0.8, 0.4, 0.6, 1.0]
    found = median_interval(values)
    assert (found.low, found.median, found.high) == (0.2, pytest.approx(0.55), 0.9)
    assert found.text() == "0.55 [0.2, 0.9]"
    # over many draws of a skewed distribution the interval covers the true median at least
    # as often as promised (97.85% for 10 values), and not far more
    rng = np.random.default_rng(0)
    draws = rng.exponential(size=(4000, 10))
    hits = sum(median_interval(row).low <= np.log(2) <= median_interval(row).high for row in draws)
    assert 0.97 <= hits / 4000 <= 0.99


def test_a_cell_pools_its_seeds_repeats():
    def run(seed, solves):
        return Record(
            solver="s", graph=f"g:{seed}", seed=seed, build_time=0.0,
            solve_time=float(np.median(solves)), build_times=[0.0] * len(solves),
            solve_times=solves,
        )  # fmt: skip

    runs = [run(0, [1.0, 2.0, 3.0]), run(1, [4.0, 5.0, 6.0])]
    assert repeat_times(runs[0]) == [1.0, 2.0, 3.0]
    found = pooled(runs)
    assert (found.low, found.median, found.high) == (1.0, 3.5, 6.0)
    assert found.over() == "6 values (2 seeds x 3 repeats)"
    medians_only = Record(solver="s", build_time=0.5, solve_time=0.25)  # no repeats kept
    assert repeat_times(medians_only) == [0.75]
    assert pooled([Record(solver="s", status="crashed")]) is None
