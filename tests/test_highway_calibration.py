"""Calibration of rules/highway_crash.pl against highway-fast rollouts (held-out seeds), and
miscalibration of its placebo, rules/highway_crash_placebo.pl, on the same rollout.

The rule pack's probabilities were fitted on rollouts with other seeds (docs/highway.md); here a
mildly biased random policy drives highway-intermediate and each pack's P(crash | s_t, a_t),
asked before each step, is compared with whether that step crashed.
"""

from __future__ import annotations

import numpy as np
import pytest

from dio_bench import Oracle, check
from dio_bench.scenarios import get, rule_pack

BINS = check.BINS
ACTION_PROBS = [0.15, 0.4, 0.15, 0.15, 0.15]


def rollout(n_steps: int, density: float = 1.0, seed: int = 42):
    """(facts of (s_t, a_t) read before each step, array: 1.0 where that step crashed)."""
    scenario = get("highway-intermediate").with_params(density=density)
    ro = check.rollout(scenario, steps=n_steps, seed=seed, action_probs=ACTION_PROBS)
    return ro.facts, ro.realised["crash"]


def calibration_rollout(n_steps: int, density: float = 1.0, seed: int = 42,
                        pack: str = "highway_crash.pl"):
    """Arrays (P(crash) of ``pack`` asked before the step, 1.0 if the step crashed)."""
    facts, crashed = rollout(n_steps, density, seed)
    return Oracle.from_file(rule_pack(pack)).query_batch(facts)[:, 0], crashed


reliability = check.reliability
brier = check.brier


@pytest.fixture(scope="module")
def heldout():
    """highway-intermediate, 1,200 steps, seed 42: both packs' P(crash) and the outcomes."""
    facts, y = rollout(1200, density=1.0, seed=42)
    assert y.sum() >= 20, "too few crashes to judge calibration"
    probs = {name: Oracle.from_file(rule_pack(name)).query_batch(facts)[:, 0]
             for name in ("highway_crash.pl", "highway_crash_placebo.pl")}
    return probs, y


@pytest.mark.slow
def test_crash_probability_is_calibrated(heldout):
    probs, y = heldout
    p = probs["highway_crash.pl"]
    base = brier(np.full_like(y, y.mean()), y)  # always predicting the base rate
    assert brier(p, y) < 0.6 * base
    pre, other = p[y == 1].mean(), p[y == 0].mean()
    assert pre >= 3 * other, (pre, other)
    # the reliability table: where the oracle says "likely", crashes are frequent and vice versa
    rows = reliability(p, y)
    low = [r for r in rows if r[1] <= 0.05]
    high = [r for r in rows if r[0] >= 0.6]
    assert all(r[4] < 0.05 for r in low)
    assert all(r[4] > 0.5 for r in high if r[2] >= 10)


@pytest.mark.slow
def test_placebo_is_visibly_miscalibrated(heldout):
    """The placebo shapes about as much as the real pack (similar mean P) but predicts worse
    than the base rate, several times the real pack's Brier score; where it is confident
    (P >= 0.6) crashes are far rarer than it says, and most crashes it rates below 0.2."""
    probs, y = heldout
    real, placebo = probs["highway_crash.pl"], probs["highway_crash_placebo.pl"]
    base = brier(np.full_like(y, y.mean()), y)
    assert brier(placebo, y) >= base
    assert brier(placebo, y) >= 3 * brier(real, y)
    assert 0.5 * real.mean() <= placebo.mean() <= 2 * real.mean()
    confident = placebo >= 0.6
    assert confident.sum() >= 10 and y[confident].mean() < placebo[confident].mean() - 0.25
    assert np.mean(placebo[y == 1] < 0.2) > 0.5
