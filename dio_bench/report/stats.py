"""Interval estimates over seeds: IQM with 95% bootstrap CIs and the probability of improvement.

rliable is what the field uses for this, but its dependency ``arch`` fails to import beside
pandas 3, so the same estimators come from scipy: IQM = 25%-trimmed mean; the CI is scipy's
percentile bootstrap over seeds (with one task per cell, rliable's stratified bootstrap is this
plain bootstrap); the probability of improvement is the Mann–Whitney statistic
P(X > Y) + P(X = Y) / 2. A fixed random state makes the same store give the same table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

REPS = 2000
SEED = 20221214


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95% interval and the number of seeds behind it."""

    point: float
    low: float
    high: float
    n: int

    def cell(self, fmt: str = "{:.2f}") -> str:
        if self.n == 0 or np.isnan(self.point):
            return "–"
        if self.n == 1:
            return fmt.format(self.point) + " (n=1)"
        return f"{fmt.format(self.point)} [{fmt.format(self.low)}, {fmt.format(self.high)}]"


def _clean(values) -> np.ndarray:
    """The finite values, sorted: so that resampling does not depend on which seed ran first."""
    return np.sort(np.asarray([v for v in values if v is not None and not np.isnan(v)],
                              dtype=np.float64))


def iqm_point(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% of the values."""
    return stats.trim_mean(x, 0.25, axis=axis)


def iqm(values) -> Estimate:
    """Interquartile mean over seeds with a 95% bootstrap CI."""
    x = _clean(values)
    if x.size == 0:
        return Estimate(np.nan, np.nan, np.nan, 0)
    point = float(iqm_point(x))
    if x.size == 1 or np.all(x == x[0]):
        return Estimate(point, point, point, int(x.size))
    res = stats.bootstrap((x,), iqm_point, n_resamples=REPS, confidence_level=0.95,
                          method="percentile", random_state=np.random.default_rng(SEED))
    return Estimate(point, float(res.confidence_interval.low),
                    float(res.confidence_interval.high), int(x.size))


def probability_of_improvement(x, y, lower_is_better: bool = False) -> float | None:
    """P(a random seed of x beats a random seed of y), ties counting half."""
    a, b = _clean(x), _clean(y)
    if a.size == 0 or b.size == 0:
        return None
    if lower_is_better:
        a, b = -a, -b
    diff = a[:, None] - b[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def mean_std(values, fmt: str = "{:.2f}") -> str:
    """``mean ± std (n)`` of pooled values, never a mean without its spread and its n."""
    x = _clean(values)
    if x.size == 0:
        return "–"
    return f"{fmt.format(x.mean())} ± {fmt.format(x.std(ddof=1) if x.size > 1 else 0.0)} (n={x.size})"
