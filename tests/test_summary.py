"""A trial's figures after the fact: convergence on synthetic curves, failures at fixed
fractions, Wilson intervals, SPL."""

from __future__ import annotations

import numpy as np
import pytest

from dio_bench.harness.summary import convergence, summarize, wilson

FRAMES = 250_000


def curve(rates, episodes=300, seed=0, failure_share=0.8):
    """A training curve with the given success rate in each of its 20 segments."""
    rng = np.random.default_rng(seed)
    out, s, f, t = [], 0, 0, 0
    for k, p in enumerate(rates, start=1):
        won = int(rng.binomial(episodes, p))
        lost = episodes - won
        crash = int(round(lost * failure_share))
        s, f, t = s + won, f + crash, t + lost - crash
        out.append({"frames": k * FRAMES // len(rates), "success": s, "failure": f,
                    "timeout": t, "return": None})
    return out


@pytest.mark.parametrize("level", [0.0, 0.3, 0.8, 0.95])
def test_a_flat_curve_at_any_level_converges_at_its_start(level):
    status, at = convergence(curve([level] * 20))
    assert status == "converged" and at == 0


def test_an_unchanged_policy_is_not_a_coin_flip():
    # the old "last 5 rates within 0.05" rule passed such a curve at a checkpoint with
    # probability 0.13-0.63; this one converges at the start almost always
    starts = [convergence(curve([0.8] * 20, seed=s)) for s in range(200)]
    assert sum(st == ("converged", 0) for st in starts) / 200 >= 0.95


def test_a_rising_curve_converges_only_once_it_flattens():
    rates = [min(0.9, 0.05 * k) for k in range(20)]  # rises to 0.9 at segment 18
    status, at = convergence(curve(rates))
    assert status == "not converged"  # flat for less than the last quarter
    rates = [min(0.8, 0.1 * k) for k in range(20)]   # flat from segment 8 (100k frames)
    status, at = convergence(curve(rates))
    assert status == "converged" and 75_000 <= at <= 100_000


def test_a_collapsed_curve_is_flagged():
    rates = [0.2, 0.5, 0.8, 0.9, 0.9, 0.9, 0.9, 0.9] + [0.35] * 12
    assert convergence(curve(rates)) == ("collapsed", None)


def test_failures_at_fixed_fractions_and_their_area():
    c = curve([0.5] * 20)
    s = summarize(c, [], None)
    assert s["frames_trained"] == FRAMES and s["train_failures_p100"] == c[-1]["failure"]
    assert s["train_failures_p25"] == c[4]["failure"] and s["train_failures_p50"] == c[9]["failure"]
    # a constant failure rate accumulates linearly: the mean of the curve is about half the end
    assert s["train_failure_auc"] == pytest.approx(c[-1]["failure"] / 2, rel=0.1)
    assert s["train_success_rate_p10"] == pytest.approx(0.5, abs=0.1)


def test_deployment_rates_wilson_and_spl():
    eps = ([{"outcome": "success", "length": 10, "return": 1.0, "metrics": {}}] * 6
           + [{"outcome": "success", "length": 20, "return": 0.8, "metrics": {}}] * 2
           + [{"outcome": "failure", "length": 3, "return": -1.0, "metrics": {}}] * 2)
    s = summarize(curve([0.5] * 20), eps, optimal_length=10)
    assert s["deploy_success"] == 0.8 and s["deploy_failure"] == 0.2 and s["deploy_timeout"] == 0
    assert s["deploy_success_lo"] < 0.8 < s["deploy_success_hi"]
    assert s["deploy_spl"] == pytest.approx((6 * 1.0 + 2 * 0.5) / 10)
    assert s["deploy_length_success_only"] == pytest.approx(12.5)
    assert s["deploy_length"] == pytest.approx((60 + 40 + 6) / 10)


def test_wilson_interval_known_values():
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    lo, hi = wilson(0, 1000)
    assert lo == 0.0 and 0.003 < hi < 0.005
