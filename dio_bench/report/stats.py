"""Interval estimates over seeds, paired comparisons, and multiple-comparison correction.

rliable is what the field uses for this, but its dependency ``arch`` fails to import beside
pandas 3, so the same estimators come from scipy:

- IQM = 25%-trimmed mean, with a 95% BCa bootstrap CI over seeds (percentile where BCa is
  undefined); with one task per cell, rliable's stratified bootstrap is this plain bootstrap;
- the paired difference of two arms: the mean over seeds of (arm − baseline) at the same seed,
  with its bootstrap CI over seed pairs (the same mean and CI draw the figures' bands);
- the probability of improvement P(X > Y) + P(X = Y)/2 (Mann–Whitney), with a CI from
  resampling seed pairs;
- p-values from the Wilcoxon signed-rank test on the pairs, Holm-corrected within a family,
  and the estimate that test is about: the Hodges–Lehmann median of the Walsh averages with
  its exact signed-rank confidence interval; for a yes/no outcome per seed (a seed learns the
  task or not), the exact McNemar test;
- the resolution of a test: the smallest effect it detects with the plan's power, and the
  paired seeds an effect of a given size needs (the paired t-test's noncentral distribution,
  scaled by the signed-rank test's asymptotic relative efficiency 3/π).

The level, the power and the estimand a direction is read from are the analysis plan's
(``dio_bench/experiments/analysis-plan.yml``).

Values are sorted (or pairs ordered by seed) before resampling and the random state is fixed,
so the same trials give the same table in whatever order they finished.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import optimize, stats

from dio_bench.experiments.analysis import plan

#: the smallest n at which each kind of interval is shown: the smallest n of the coverage
#: simulation on resampled real rows (``docs/statistics.md``, :mod:`dio_bench.report.checks`)
#: from which it covers at least :data:`REQUIRED_COVERAGE` at every n simulated; None: at no
#: n simulated (the seeds' heavy tails, such as a collapsed seed's crash count, keep the
#: mean's bootstrap and t intervals near 85-88% even at 20 seeds). Below it a cell shows the
#: estimate without an interval rather than one that is not a 95% interval.
SHOWN_FROM: dict[str, int | None] = {"iqm": 10, "mean": None, "hodges-lehmann": 6,
                                     "improvement": 6}
REQUIRED_COVERAGE = 0.93

REPS = 2000
SEED = 20221214
#: the significance level every decision of the leaderboards uses (the analysis plan's)
ALPHA = float(plan().rules("leaderboard")["level"])
#: the power detectable effects and seeds needed are quoted at (the analysis plan's)
POWER = float(plan().rules("leaderboard")["power"])
#: the signed-rank test's asymptotic relative efficiency against the t-test (normal data): it
#: needs about 1/ARE times the pairs for the same power
ARE = 3 / np.pi


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95% interval and the number of seeds (or pairs) behind it."""

    point: float
    low: float
    high: float
    n: int

    def cell(self, fmt: str = "{:.2f}") -> str:
        """``point [low, high] n=N``; a single value says so instead of showing an interval."""
        if self.n == 0 or np.isnan(self.point):
            return "–"
        if self.n == 1:
            return fmt.format(self.point) + " (n=1)"
        if np.isnan(self.low) or np.isnan(self.high):
            return f"{fmt.format(self.point)} n={self.n}"  # no interval that covers 95%
        return f"{fmt.format(self.point)} [{fmt.format(self.low)}, {fmt.format(self.high)}] n={self.n}"


NONE = Estimate(np.nan, np.nan, np.nan, 0)


def _clean(values) -> np.ndarray:
    """The finite values, sorted: so that resampling does not depend on which seed ran first."""
    return np.sort(np.asarray([v for v in values if v is not None and not np.isnan(v)],
                              dtype=np.float64))


def iqm_point(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% of the values along ``axis``.

    ``scipy.stats.trim_mean(x, 0.25, axis=axis)`` to the bit, the same partition and the same
    mean, without its per-call checks: the bootstrap calls this tens of thousands of times
    per page regeneration (`dio-bench leaderboard` from the export took 0.89x the time;
    tests/test_stats.py holds the two equal)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0 or np.isnan(x).any():  # (scipy's own way: NaN, or its NaN path)
        return stats.trim_mean(x, 0.25, axis=axis)
    # scipy takes the axis last, and a mean's bits depend on the layout it runs over
    x = np.moveaxis(x, axis, -1)
    n = x.shape[-1]
    cut = int(0.25 * n)
    return np.mean(np.partition(x, (cut, n - cut - 1), -1)[..., cut:n - cut], axis=-1)


def _bootstrap(data: tuple[np.ndarray, ...], statistic, paired: bool = False) -> tuple[float, float]:
    for method in ("BCa", "percentile"):
        # BCa is undefined for some samples (scipy warns and returns NaN): fall back, quietly
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                res = stats.bootstrap(data, statistic, n_resamples=REPS, confidence_level=0.95,
                                      method=method, paired=paired, vectorized=True,
                                      random_state=np.random.default_rng(SEED))
            except (ValueError, FloatingPointError):
                continue
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if np.isfinite(lo) and np.isfinite(hi):
            return lo, hi
    return np.nan, np.nan


def _shown(kind: str, est: Estimate, all_n: bool) -> Estimate:
    """``est`` with its interval only where :data:`SHOWN_FROM` shows that kind at its n (and
    the interval has a width: equal values give no 95% interval): else NaN bounds, which the
    cell writes as "no 95% CI". ``all_n``: the interval at any n (the coverage simulation)."""
    start = SHOWN_FROM[kind]
    hide = (not all_n and (start is None or est.n < start)) or est.low == est.high
    return Estimate(est.point, np.nan, np.nan, est.n) if hide and est.n > 1 else est


def iqm(values, all_n: bool = False) -> Estimate:
    """Interquartile mean over seeds with a 95% bootstrap CI (shown from
    ``SHOWN_FROM["iqm"]`` seeds)."""
    x = _clean(values)
    if x.size == 0:
        return NONE
    point = float(iqm_point(x))
    if x.size == 1 or np.all(x == x[0]):
        return _shown("iqm", Estimate(point, point, point, int(x.size)), all_n)
    lo, hi = _bootstrap((x,), iqm_point)
    return _shown("iqm", Estimate(point, lo, hi, int(x.size)), all_n)


def paired_seeds(x: dict[int, float], y: dict[int, float]) -> list[int]:
    """The seeds at which both arms have a finite value, in order."""
    return sorted(s for s in set(x) & set(y)
                  if x[s] is not None and y[s] is not None
                  and np.isfinite(x[s]) and np.isfinite(y[s]))


def pairs(x: dict[int, float], y: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
    """The values of two arms at the seeds both have (finite), ordered by seed."""
    seeds = paired_seeds(x, y)
    return (np.array([x[s] for s in seeds], dtype=float),
            np.array([y[s] for s in seeds], dtype=float))


def mean(values, all_n: bool = False) -> Estimate:
    """Mean of ``values`` (in the order given) with a 95% bootstrap CI (shown from
    ``SHOWN_FROM["mean"]`` values: on the rows simulated, at no n up to 20)."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return NONE
    point = float(x.mean())
    if x.size == 1 or np.all(x == x[0]):
        return _shown("mean", Estimate(point, point, point, int(x.size)), all_n)
    lo, hi = _bootstrap((x,), np.mean)
    return _shown("mean", Estimate(point, lo, hi, int(x.size)), all_n)


def iqm_band(values) -> tuple[float, float]:
    """The IQM's 95% interval of ``values`` in any order, as seaborn's ``errorbar`` callable
    takes it (NaN where the tables show none): the figures' bands are the tables' intervals."""
    est = iqm(values)
    return est.low, est.high


def paired_difference(a: np.ndarray, b: np.ndarray, all_n: bool = False) -> Estimate:
    """Mean of a − b over seed pairs, with a 95% bootstrap CI over the pairs."""
    return mean(np.asarray(a, dtype=float) - np.asarray(b, dtype=float), all_n)


def _poi(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    diff = np.expand_dims(x, -1) - np.expand_dims(y, -2)
    return (diff > 0).mean(axis=(-2, -1)) + 0.5 * (diff == 0).mean(axis=(-2, -1))


def probability_of_improvement(a: np.ndarray, b: np.ndarray, lower_is_better: bool = False,
                               all_n: bool = False) -> Estimate:
    """P(a seed of arm a beats a seed of arm b), ties counting half, with a CI from resampling
    seed pairs. Only defined (n >= 2) where both arms have at least two seeds."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if lower_is_better:
        a, b = -a, -b
    n = min(a.size, b.size)
    if n < 2:
        return NONE
    point = float(_poi(a, b))
    if a.size == b.size:
        lo, hi = _bootstrap((a, b), _poi, paired=True)
    else:
        lo, hi = _bootstrap((np.sort(a), np.sort(b)), _poi)
    return _shown("improvement", Estimate(point, lo, hi, int(n)), all_n)


#: |differences| equal to this many significant digits are one value (a float sum such as
#: 0.1 + 0.2 and 0.3 tie): ranks and ties are taken on them
TIE_DIGITS = 12
#: up to this many pairs the signed-rank p is exact, ties and zeros included (the null
#: distribution by dynamic programming over the ranks); beyond, the normal approximation
EXACT_UP_TO = 50


def _subset_sums(weights: np.ndarray) -> np.ndarray:
    """How many subsets of the positive integer ``weights`` have each sum 0 … sum(weights):
    the signed-rank null distribution, each weight's sign being + or − with equal chance."""
    counts = np.zeros(int(np.sum(weights)) + 1)
    counts[0] = 1.0
    for w in weights:
        counts[w:] += counts[:-w].copy()
    return counts


def _rounded(d: np.ndarray) -> np.ndarray:
    return np.array([float(f"{v:.{TIE_DIGITS}g}") for v in d], dtype=float)


def exact_signed_rank_p(d: np.ndarray) -> float:
    """The exact two-sided p of the Wilcoxon signed-rank test of the differences ``d``, with
    tied |d| given their mean rank and zeros' ranks split half to each side (scipy's
    ``zero_method="zsplit"``): the probability, over the 2^m equally likely signs of the m
    non-zero differences, of a rank sum at least as far from its mean as the observed one.
    The zeros' half ranks are the same under every sign flip, so they shift nothing."""
    d = _rounded(np.asarray(d, dtype=float))
    ranks = stats.rankdata(np.abs(d))
    weights = np.rint(2 * ranks[d != 0]).astype(int)  # half ranks -> whole numbers
    if weights.size == 0:
        return 1.0
    observed = int(weights[d[d != 0] > 0].sum())
    counts = _subset_sums(weights)
    total = counts.sum()
    upper, lower = counts[observed:].sum() / total, counts[:observed + 1].sum() / total
    return float(min(1.0, 2 * min(upper, lower)))


def signed_rank_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided p-value of the Wilcoxon signed-rank test on the pairs (1 when all tie):
    exact up to :data:`EXACT_UP_TO` pairs (:func:`exact_signed_rank_p`), else scipy's normal
    approximation with the same treatment of ties and zeros."""
    d = _rounded(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    if d.size < 2:
        return np.nan
    if np.all(d == 0):
        return 1.0
    if d.size <= EXACT_UP_TO:
        return exact_signed_rank_p(d)
    return float(stats.wilcoxon(d, zero_method="zsplit", alternative="two-sided").pvalue)


def exact_mcnemar(a: np.ndarray, b: np.ndarray) -> tuple[int, int, float]:
    """A paired yes/no outcome (``a[i]``, ``b[i]`` at seed pair i): the pairs where only a
    says yes, those where only b does, and the two-sided exact McNemar p (a binomial test of
    the first count among the discordant pairs; 1 when there are none). Its smallest p with
    d discordant pairs is :func:`smallest_p` (d)."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    if only_a + only_b == 0:
        return only_a, only_b, 1.0
    return only_a, only_b, float(stats.binomtest(only_a, only_a + only_b, 0.5).pvalue)


def smallest_p(n: int) -> float:
    """The smallest two-sided signed-rank p that ``n`` non-zero paired differences can give
    (all of one sign): below ``alpha`` only from this many pairs on, whatever the effect.
    Differences of zero do not count: their half ranks fall on both sides under every sign
    flip, so ``n`` pairs of which ``z`` tie reach at best ``smallest_p(n - z)``."""
    return min(1.0, 2.0 / 2.0**n)


def nonzero(a: np.ndarray, b: np.ndarray) -> int:
    """How many pairs differ (to :data:`TIE_DIGITS` significant digits): the pairs that
    count towards :func:`smallest_p`."""
    d = _rounded(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    return int(np.count_nonzero(d))




def hodges_lehmann(a: np.ndarray, b: np.ndarray, confidence: float = 0.95,
                   all_n: bool = False) -> Estimate:
    """The Hodges–Lehmann estimate of the paired shift a − b: the median of the Walsh averages
    (d_i + d_j)/2, i <= j, of the differences, the estimate the signed-rank test is about.

    Its interval is the exact one that inverts the signed-rank test: the (c+1)-th smallest and
    largest Walsh averages, c the largest rank sum whose one-sided null probability is at most
    (1 − confidence)/2 (ties ignored, as the textbook interval does; it then covers at least
    ``confidence``). Below 6 pairs no such c exists at 95% (2/2^5 > 0.05): the bounds are NaN
    and the cell says the sample is too small, rather than showing an interval that is not one.
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    n = d.size
    if n == 0:
        return NONE
    i, j = np.triu_indices(n)
    walsh = np.sort((d[i] + d[j]) / 2)
    point = float(np.median(walsh))
    if n == 1:
        return Estimate(point, point, point, 1)
    counts = _subset_sums(np.arange(1, n + 1))  # untied ranks
    below = np.cumsum(counts) / counts.sum()  # P(T+ <= t)
    c = int(np.searchsorted(below, (1 - confidence) / 2, side="right")) - 1
    if c < 0:
        return Estimate(point, np.nan, np.nan, n)
    return _shown("hodges-lehmann",
                  Estimate(point, float(walsh[c]), float(walsh[walsh.size - 1 - c]), n), all_n)


def _t_power(n, effect: float, level: float) -> np.ndarray:
    """Power of the two-sided paired t-test of ``n`` pairs (a number or an array of them) at
    ``level`` for a standardised effect (shift / sd of the differences)."""
    n = np.asarray(n)
    df = n - 1
    crit = stats.t.ppf(1 - level / 2, df)
    nc = effect * np.sqrt(n)
    power = stats.nct.sf(crit, df, nc) + stats.nct.cdf(-crit, df, nc)
    return np.where(np.isnan(power), 1.0, power)  # scipy's nct gives NaN far out: power ~ 1


def detectable(n: int, sd: float, tests: int = 1, level: float = ALPHA,
               power: float = POWER) -> float:
    """The smallest shift that ``n`` paired seeds detect with ``power`` in a Holm family of
    ``tests`` tests, at its strictest step (level / tests), for differences of standard
    deviation ``sd``: the paired t-test's, divided by √ARE for the signed-rank test. (An sd
    swollen by one collapsed seed makes it conservative: a rank test hardly notices such a
    seed.) Infinite
    where no p of ``n`` pairs can fall below that level, whatever the effect; NaN where the
    spread is unknown (fewer than 2 pairs)."""
    strict = level / tests
    if n < 2 or not np.isfinite(sd):
        return np.nan
    if smallest_p(n) >= strict:
        return np.inf
    if sd == 0:
        return 0.0
    effect = optimize.brentq(lambda e: float(_t_power(n, e, strict)) - power, 1e-9, 1e3)
    return float(effect * sd / np.sqrt(ARE))


#: the most seeds :func:`seeds_needed` looks for (beyond, it says "more than")
MAX_SEEDS = 1000
_SCAN_BLOCK = 64


def seeds_needed(shift: float, sd: float, tests: int = 1, level: float = ALPHA,
                 power: float = POWER) -> int | None:
    """The paired seeds that detect a shift of ``shift`` with ``power`` (same family and
    scaling as :func:`detectable`); None where no number up to :data:`MAX_SEEDS` does (or
    the shift is zero)."""
    if not (np.isfinite(shift) and np.isfinite(sd)) or shift == 0:
        return None
    strict = level / tests
    n = 2
    while smallest_p(n) >= strict:
        n += 1
    if sd == 0:
        return n
    effect = abs(shift) * np.sqrt(ARE) / sd
    # the first m whose power reaches ``power``, scanned a block of m at a time: one scipy call
    # per block (each call costs ~0.4 ms of overhead, and a page asks for hundreds of m each)
    for start in range(n, MAX_SEEDS + 1, _SCAN_BLOCK):
        m = np.arange(start, min(start + _SCAN_BLOCK, MAX_SEEDS + 1))
        hit = np.flatnonzero(_t_power(m, effect, strict) >= power)
        if hit.size:
            return int(m[hit[0]])
    return None


def bonferroni(p: float, tests: int) -> float:
    """``p`` corrected for being the best of ``tests`` tries (capped at 1)."""
    return min(1.0, tests * p)


def holm_floor(n: int, tests: int = 1) -> float:
    """The smallest Holm-corrected p a family of ``tests`` tests can reach when its most
    informative test has ``n`` pairs (signed-rank) or ``n`` discordant pairs (exact McNemar):
    Holm multiplies the family's smallest p by ``tests``, and that p is at best
    :func:`smallest_p`."""
    return bonferroni(smallest_p(n), tests)


def undecidable(n: int, tests: int = 1, alpha: float = ALPHA, zeros: int = 0) -> str:
    """Why no test of ``n`` pairs (``zeros`` of them equal) among ``tests`` Holm-corrected ones
    can reach ``alpha`` ('' when one can): Holm multiplies the family's smallest p by
    ``tests``, and that p is at best :func:`smallest_p` of the pairs that differ. Names
    whichever floor blocks, raw before corrected, rather than letting "not separated" read as
    "no effect"."""
    floor = holm_floor(n - zeros, tests)
    if floor < alpha:
        return ""
    if zeros == n:
        return f"all {n} paired seeds are equal: no signed-rank test can separate the arms"
    raw = smallest_p(n - zeros)
    seeds = f"{n} paired seeds" + (f" ({zeros} of them equal)" if zeros else "")
    if raw >= alpha:
        # Too few pairs for even one uncorrected test: the raw floor is the number that
        # blocks, and Holm's (often capped at 1) would hide it.
        before = f" even before Holm's correction for {tests} tests" if tests > 1 else ""
        return f"with {seeds} no signed-rank p falls below {raw:.3g}{before}"
    return (f"with {seeds} and {tests} tests no Holm-corrected signed-rank p falls "
            f"below {floor:.3g}")


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm–Bonferroni adjusted p-values (NaN entries are left out of the family and kept)."""
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, np.nan)
    idx = np.flatnonzero(~np.isnan(p))
    m = idx.size
    if m == 0:
        return out.tolist()
    order = idx[np.argsort(p[idx], kind="mergesort")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()
