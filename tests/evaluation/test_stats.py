"""The Wilson interval against known values and its invariants."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cellctl.evaluation.stats import pooled_rate, wilson_interval


def test_wilson_matches_published_values() -> None:
    # Brown, Cai & DasGupta / any textbook: 8 of 10 -> [0.490, 0.943]
    low, high = wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=1e-3)
    assert high == pytest.approx(0.9433, abs=1e-3)
    # 45 of 50
    low, high = wilson_interval(45, 50)
    assert low == pytest.approx(0.7864, abs=1e-3)
    assert high == pytest.approx(0.9565, abs=1e-3)


def test_wilson_edges_include_the_boundary() -> None:
    assert wilson_interval(0, 50)[0] == 0.0
    assert wilson_interval(0, 50)[1] == pytest.approx(0.0713, abs=1e-3)
    assert wilson_interval(50, 50)[1] == 1.0
    assert wilson_interval(50, 50)[0] == pytest.approx(0.9287, abs=1e-3)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_wilson_rejects_impossible_counts() -> None:
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError):
        wilson_interval(-1, 10)


@given(st.integers(1, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_contains_the_rate_and_stays_in_unit_interval(sn: tuple[int, int]) -> None:
    s, n = sn
    low, high = wilson_interval(s, n)
    assert 0.0 <= low <= s / n <= high <= 1.0


def test_pooling_over_seeds_sums_attempts() -> None:
    successes, attempts, rate, low, high = pooled_rate([(40, 50), (45, 50), (50, 50)])
    assert (successes, attempts) == (135, 150)
    assert rate == pytest.approx(0.9)
    assert (low, high) == wilson_interval(135, 150)
    # more attempts, narrower interval than a single seed at the same rate
    single = wilson_interval(45, 50)
    assert high - low < single[1] - single[0]
