"""Calibration of rules/highway_crash.pl against highway-fast rollouts (held-out seeds).

The rule pack's probabilities were fitted on rollouts with other seeds (docs/highway.md); here a
mildly biased random policy drives highway-intermediate and the oracle's P(crash | s_t, a_t),
asked before each step, is compared with whether that step crashed.
"""

from __future__ import annotations

import numpy as np
import pytest

from dio_bench import Oracle
from dio_bench.envs.highway import highway_facts, make_highway
from dio_bench.scenarios import FAILURE, rule_pack

BINS = (0.0, 0.01, 0.05, 0.1, 0.2, 0.4, 0.6, 1.0 + 1e-9)


def calibration_rollout(n_steps: int, density: float = 1.0, seed: int = 42):
    """Arrays (P(crash) asked before the step, 1.0 if the step crashed)."""
    oracle = Oracle.from_file(rule_pack("highway_crash.pl"))
    env = make_highway(density=density)
    rng = np.random.default_rng(seed)
    probs, crashed = [], []
    env.reset(seed=seed)
    ep = 0
    while len(probs) < n_steps:
        a = int(rng.choice(5, p=[0.15, 0.4, 0.15, 0.15, 0.15]))
        probs.append(oracle.query(highway_facts(env.unwrapped, a))["crash"])
        _, _, term, trunc, info = env.step(a)
        crashed.append(float(info.get("outcome") == FAILURE))
        if term or trunc:
            ep += 1
            env.reset(seed=seed + ep)
    env.close()
    return np.array(probs), np.array(crashed)


def reliability(p: np.ndarray, y: np.ndarray, bins=BINS):
    """Rows (lo, hi, n, mean P, observed crash frequency) of the non-empty probability bins."""
    rows = []
    for lo, hi in zip(bins, bins[1:]):
        m = (p >= lo) & (p < hi)
        if m.any():
            rows.append((lo, hi, int(m.sum()), float(p[m].mean()), float(y[m].mean())))
    return rows


@pytest.mark.slow
def test_crash_probability_is_calibrated():
    p, y = calibration_rollout(1200, density=1.0, seed=42)
    assert y.sum() >= 20, "too few crashes to judge calibration"
    brier = float(np.mean((p - y) ** 2))
    base = float(np.mean((y.mean() - y) ** 2))  # always predicting the base rate
    assert brier < 0.6 * base
    pre, other = p[y == 1].mean(), p[y == 0].mean()
    assert pre >= 3 * other, (pre, other)
    # the reliability table: where the oracle says "likely", crashes are frequent and vice versa
    rows = reliability(p, y)
    low = [r for r in rows if r[1] <= 0.05]
    high = [r for r in rows if r[0] >= 0.6]
    assert all(r[4] < 0.05 for r in low)
    assert all(r[4] > 0.5 for r in high if r[2] >= 10)
