"""Statistics over seeds: IQM, bootstrap CIs, probability of improvement."""

from __future__ import annotations

import numpy as np
import pytest

from dio_bench.report.stats import iqm, mean_std, probability_of_improvement


def test_iqm_is_the_mean_of_the_middle_half():
    est = iqm([1, 2, 3, 4, 100, 5, 6, 7])  # the outlier and the smallest are trimmed
    assert est.point == pytest.approx(np.mean([3, 4, 5, 6])) and est.n == 8
    assert est.low <= est.point <= est.high


def test_interval_is_reproducible_and_independent_of_seed_order():
    values = [0.91, 0.82, 0.77, 0.95, 0.60]
    a, b = iqm(values), iqm(values[::-1])
    assert (a.low, a.high) == (b.low, b.high) and a.low < a.high


def test_degenerate_cases_keep_their_n():
    assert iqm([]).n == 0 and iqm([]).cell() == "–"
    assert iqm([0.5]).cell() == "0.50 (n=1)"
    assert iqm([None, 2.0, 2.0]).cell("{:.0f}") == "2 [2, 2]"


def test_probability_of_improvement():
    assert probability_of_improvement([3, 4], [1, 2]) == 1.0
    assert probability_of_improvement([1, 2], [1, 2]) == 0.5
    assert probability_of_improvement([10], [20], lower_is_better=True) == 1.0
    assert probability_of_improvement([], [1]) is None


def test_mean_std_always_shows_spread_and_n():
    assert mean_std([1.0, 3.0]) == "2.00 ± 1.41 (n=2)"
    assert mean_std([]) == "–"
