"""Statistics: interval coverage on synthetic data, paired comparisons, Holm, P(improvement)."""

from __future__ import annotations

import numpy as np
import pytest

from scipy import stats

from dio_bench.report.stats import (exact_mcnemar, holm, iqm, iqm_point, paired_difference,
                                    pairs, probability_of_improvement, signed_rank_p)


def test_iqm_is_the_mean_of_the_middle_half():
    est = iqm([1, 2, 3, 4, 100, 5, 6, 7], all_n=True)  # the outlier and the smallest trimmed
    assert est.point == pytest.approx(np.mean([3, 4, 5, 6])) and est.n == 8
    assert est.low <= est.point <= est.high


def test_iqm_point_is_scipys_trim_mean_to_the_bit():
    # the committed pages' intervals were computed with scipy's trim_mean: the faster one must
    # give the same bits, or every page would change (ties, NaN, 1-D, 2-D along either axis)
    rng = np.random.default_rng(7)
    for case in range(3000):
        n = int(rng.integers(1, 45))
        x = rng.normal(size=(int(rng.integers(1, 20)), n) if case % 3 == 0 else n)
        x *= 10 ** rng.uniform(-3, 4)
        if case % 4 == 0:
            x = np.round(x)
        if case % 50 == 0:
            x.flat[rng.integers(x.size)] = np.nan
        for axis in range(x.ndim):
            want, got = stats.trim_mean(x, 0.25, axis=axis), iqm_point(x, axis=axis)
            assert np.shape(got) == np.shape(want), (case, axis)
            assert np.asarray(got).tobytes() == np.asarray(want).tobytes(), (case, axis)


def test_interval_is_reproducible_and_independent_of_seed_order():
    values = [0.91, 0.82, 0.77, 0.95, 0.60]
    a, b = iqm(values, all_n=True), iqm(values[::-1], all_n=True)
    assert (a.low, a.high) == (b.low, b.high) and a.low < a.high


def test_every_cell_shows_its_n():
    assert iqm([]).n == 0 and iqm([]).cell() == "–"
    assert iqm([0.5]).cell() == "0.50 (n=1)"
    # equal values have no interval, at any n (and never a zero-width one)
    assert iqm([None, 2.0, 2.0], all_n=True).cell("{:.0f}") == "2 n=2"


@pytest.mark.parametrize("estimator, truth", [
    # (normal data: the methods' own coverage at 20 seeds; the pages' rule for showing them
    # comes from real rows, tests/test_statistics_checks.py)
    (lambda x, y: iqm(x, all_n=True), 10.0),        # IQM of a symmetric law is its centre
    (lambda x, y: paired_difference(x, y, all_n=True), 1.5),  # mean paired difference
])
def test_intervals_cover_the_true_value_about_95_percent(estimator, truth):
    rng = np.random.default_rng(7)
    hits, reps = 0, 300
    for _ in range(reps):
        y = rng.normal(10.0, 2.0, size=20)
        x = y + rng.normal(1.5, 1.0, size=20) if truth == 1.5 else rng.normal(10.0, 2.0, size=20)
        e = estimator(x, y)
        hits += e.low <= truth <= e.high
    assert 0.90 <= hits / reps <= 0.99, hits / reps


def test_probability_of_improvement():
    assert probability_of_improvement([1, 2, 3], [1, 2, 3]).point == 0.5
    assert probability_of_improvement([3, 4], [1, 2]).point == 1.0
    assert probability_of_improvement([10, 11], [20, 21], lower_is_better=True).point == 1.0
    e = probability_of_improvement([0.1, 0.5, 0.9, 0.3], [0.2, 0.4, 0.8, 0.6], all_n=True)
    assert e.low <= e.point <= e.high and e.n == 4
    # one seed is no evidence: not shown
    assert probability_of_improvement([1.0], [2.0]).n == 0


def test_holm_matches_a_hand_computed_case():
    # sorted p: 0.01 (x4 = 0.04), 0.02 (x3 = 0.06), 0.03 (x2 = 0.06), 0.04 (x1 = 0.04 -> 0.06)
    assert holm([0.04, 0.01, 0.03, 0.02]) == pytest.approx([0.06, 0.04, 0.06, 0.06])
    out = holm([0.5, float("nan"), 0.01])
    assert out[0] == pytest.approx(0.5) and np.isnan(out[1]) and out[2] == pytest.approx(0.02)
    assert holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm([0.01, 0.04]) == pytest.approx([0.02, 0.04])  # never below an earlier step


def test_pairs_use_the_seeds_both_arms_have():
    a, b = pairs({0: 1.0, 1: 2.0, 2: 3.0}, {1: 5.0, 2: 7.0, 3: 0.0})
    assert a.tolist() == [2.0, 3.0] and b.tolist() == [5.0, 7.0]
    d = paired_difference(a, b)
    assert d.point == pytest.approx(-3.5) and d.n == 2


def test_signed_rank_test():
    rng = np.random.default_rng(0)
    y = rng.normal(size=20)
    assert signed_rank_p(y + 2.0, y) < 0.001
    assert signed_rank_p(y, y) == 1.0
    assert np.isnan(signed_rank_p([1.0], [2.0]))


def _exact_permutation_p(d) -> float:
    """scipy's permutation test over every one of the 2^n sign flips of the differences, on
    the zsplit signed-rank statistic: the reference the exact test must equal."""
    from scipy import stats

    def r_plus(x, axis=-1):
        r = stats.rankdata(np.abs(x), axis=axis)
        return np.sum((x > 0) * r, axis=axis) + np.sum((x == 0) * r, axis=axis) / 2

    return float(stats.permutation_test((np.asarray(d, dtype=float),), r_plus,
                                        permutation_type="samples", vectorized=True,
                                        n_resamples=np.inf, batch=2**15,
                                        alternative="two-sided").pvalue)


@pytest.mark.parametrize(("n", "draws"), [(2, 5), (5, 5), (9, 5), (13, 3), (14, 3), (20, 2)])
def test_signed_rank_p_with_ties_and_zeros_is_the_exact_permutation_test(n, draws):
    """Counts (crashes, successes) tie and zero often at few seeds: the p is the exact one
    up to 20 pairs and beyond (scipy's own wilcoxon turns to the normal approximation above
    13 tied pairs, which moved shown p by up to 0.04)."""
    rng = np.random.default_rng(n)
    for _ in range(draws):
        a, b = rng.integers(0, 4, size=(2, n)).astype(float)  # ties and zeros, most draws
        d = a - b
        if np.all(d == 0):
            continue
        assert signed_rank_p(a, b) == pytest.approx(_exact_permutation_p(d), rel=1e-9), (a, b)


@pytest.mark.parametrize("n", [5, 9, 14, 20])
def test_without_ties_it_is_scipys_exact_test(n):
    from scipy import stats

    d = np.random.default_rng(n).normal(size=n)
    expected = stats.wilcoxon(d, method="exact").pvalue
    assert signed_rank_p(d, np.zeros(n)) == pytest.approx(expected, rel=1e-9)


def test_float_sums_that_are_one_value_tie():
    # 0.3 and 0.1 + 0.2 differ in the last bit: without rounding they would not tie
    a = np.array([0.1 + 0.2, 0.3, 0.5, -0.2, 0.7, 0.9])
    tied = np.array([0.3, 0.3, 0.5, -0.2, 0.7, 0.9])
    assert signed_rank_p(a, np.zeros(6)) == signed_rank_p(tied, np.zeros(6))
    assert signed_rank_p(a, np.zeros(6)) == pytest.approx(_exact_permutation_p(tied), rel=1e-9)


@pytest.mark.parametrize("n", [3, 5, 6, 10])
def test_smallest_p_is_what_n_pairs_of_one_sign_give(n):
    from dio_bench.report.stats import smallest_p

    one_sign = np.arange(1.0, n + 1)  # distinct differences, all positive
    assert signed_rank_p(one_sign, np.zeros(n)) == pytest.approx(smallest_p(n))
    assert (smallest_p(n) < 0.05) == (n >= 6)


def test_undecidable_names_the_floor_only_when_it_blocks_alpha():
    from dio_bench.report.stats import undecidable

    assert undecidable(5) == "with 5 paired seeds no signed-rank p falls below 0.0625"
    assert undecidable(6) == ""  # 0.03125 < 0.05
    # Holm multiplies the family's smallest p by the number of tests
    assert undecidable(6, tests=2) == ("with 6 paired seeds and 2 tests no Holm-corrected "
                                       "signed-rank p falls below 0.0625")
    assert undecidable(10, tests=36).endswith("falls below 0.0703")
    # too few pairs for even one uncorrected test: the raw floor is named, not Holm's capped 1
    assert undecidable(2, tests=4) == ("with 2 paired seeds no signed-rank p falls below 0.5 "
                                       "even before Holm's correction for 4 tests")
    assert undecidable(20, tests=36) == ""


def test_exact_mcnemar_counts_the_discordant_pairs_only():
    learns = np.array([1, 1, 1, 0, 1, 0], dtype=bool)
    base = np.array([1, 0, 0, 0, 0, 1], dtype=bool)
    # 3 pairs where only the arm learns, 1 where only the base does; the agreeing pairs
    # (seeds 0 and 3) do not count: P(X <= 1 or X >= 3 | Bin(4, 1/2)) = 10/16
    assert exact_mcnemar(learns, base) == (3, 1, pytest.approx(10 / 16))
    assert exact_mcnemar(learns, learns) == (0, 0, 1.0)
    # d discordant pairs of one side give the smallest p there is, 2 / 2^d
    assert exact_mcnemar(np.ones(5, bool), np.zeros(5, bool))[2] == pytest.approx(2 / 2**5)



@pytest.mark.parametrize("n", [6, 7, 10, 13, 20])
def test_the_hodges_lehmann_interval_is_the_set_of_shifts_the_exact_test_keeps(n):
    """The interval inverts the exact signed-rank test: a shift inside it is not rejected at
    5% (two-sided), one just outside is; and the estimate is the median of the Walsh
    averages."""
    from dio_bench.report.stats import hodges_lehmann

    d = np.random.default_rng(n).normal(1.0, 2.0, size=n)
    est = hodges_lehmann(d, np.zeros(n))
    i, j = np.triu_indices(n)
    assert est.point == pytest.approx(np.median((d[i] + d[j]) / 2))
    for shift in (est.low + 1e-9, (est.low + est.high) / 2, est.high - 1e-9):
        assert signed_rank_p(d - shift, np.zeros(n)) > 0.05
    for shift in (est.low - 1e-6, est.high + 1e-6):
        assert signed_rank_p(d - shift, np.zeros(n)) <= 0.05


def test_below_six_pairs_there_is_no_95_percent_signed_rank_interval():
    from dio_bench.report.stats import hodges_lehmann

    est = hodges_lehmann(np.arange(1.0, 6.0), np.zeros(5))
    assert est.point == 3.0 and np.isnan(est.low) and np.isnan(est.high)
    assert est.cell("{:.1f}") == "3.0 n=5"  # no brackets: no interval, never a zero-width one


def test_zero_differences_raise_the_floor_and_all_equal_pairs_decide_nothing():
    from dio_bench.report.stats import nonzero, smallest_p, undecidable

    a, b = np.array([1.0, 2, 3, 4, 5, 6, 7, 8]), np.array([0.0, 0, 0, 0, 0, 0, 7, 8])
    assert nonzero(a, b) == 6
    # the 2 equal pairs cannot help: all 6 others of one sign give the smallest p of 6 pairs
    assert signed_rank_p(a, b) == pytest.approx(smallest_p(6))
    assert undecidable(8, zeros=4) == ("with 8 paired seeds (4 of them equal) no signed-rank "
                                       "p falls below 0.125")
    assert undecidable(8, zeros=2) == ""
    assert undecidable(5, zeros=5).startswith("all 5 paired seeds are equal")
    assert smallest_p(0) == 1.0


def test_detectable_shift_and_seeds_needed_agree_and_respect_the_floor():
    from dio_bench.report.stats import detectable, seeds_needed

    # the paired t-test needs 34 pairs for a standardised effect of 0.5 at 80% power (5%);
    # the signed-rank test 1/ARE = pi/3 times as many
    assert seeds_needed(0.5, 1.0) == 35
    assert detectable(35, 1.0) <= 0.5 < detectable(34, 1.0)
    # a family of 8 tests: Holm's strictest level is 0.05/8, which needs more seeds
    assert seeds_needed(0.5, 1.0, tests=8) > 35
    # 5 pairs can never reach 0.05, whatever the effect; a spread of 0 needs only the floor
    assert detectable(5, 1.0) == np.inf and seeds_needed(3.0, 0.0) == 6
    assert seeds_needed(0.0, 1.0) is None and np.isnan(detectable(1, 1.0))
    # larger spread, larger detectable shift; more seeds, smaller
    assert detectable(10, 2.0) == pytest.approx(2 * detectable(10, 1.0))
    assert detectable(20, 1.0) < detectable(10, 1.0)

