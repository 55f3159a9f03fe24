"""Across scenarios (rliable's estimators): the pool, the stratified IQM and the averaged
probability of improvement on hand-made runs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dio_bench.report import aggregate, stats


def runs(methods=("none", "dio", "penalty", "placebo"), scenarios=("a", "b"), seeds=6):
    out = []
    for k, s in enumerate(scenarios):
        for m in methods:
            for seed in range(seeds):
                lift = {"none": 0.0, "dio": 0.2}.get(m, 0.1)
                out.append({"scenario": s, "method": m, "seed": seed,
                            "deploy_success": min(1.0, 0.5 + lift + 0.01 * seed + 0.05 * k),
                            "failures_vs_none": 1.0 - lift + 0.01 * seed})
    return pd.DataFrame(out)


def test_the_pool_is_the_scenarios_every_core_method_ran_on():
    r = pd.concat([runs(), runs(methods=("none", "dio", "plpg"), scenarios=("c",))])
    scenarios, methods = aggregate.pool(r)
    assert scenarios == ["a", "b"]  # c lacks penalty and placebo
    assert methods == ["none", "dio", "penalty", "placebo"]  # plpg ran on c only


def test_the_stratified_iqm_is_the_pooled_iqm_with_an_interval_around_it():
    r = runs()
    parts = aggregate._by_scenario(r, "dio", "deploy_success", ["a", "b"])
    est = aggregate.stratified_iqm(parts, "deploy_success")
    pooled = np.sort(np.concatenate([p["deploy_success"].to_numpy() for p in parts]))
    assert est.point == pytest.approx(float(stats.iqm_point(pooled))) and est.n == 12
    assert est.low <= est.point <= est.high


def test_the_averaged_probability_of_improvement():
    r = runs()
    # dio beats none on every seed pair in both scenarios, for both scores
    assert aggregate.average_poi(r, "dio", "none", "deploy_success", ["a", "b"],
                                 False).point == pytest.approx(1.0, abs=0.1)
    assert aggregate.average_poi(r, "dio", "none", "failures_vs_none", ["a", "b"],
                                 True).point > 0.9
    # none against itself: a half
    assert aggregate.average_poi(r, "none", "none", "deploy_success", ["a", "b"],
                                 False).point == pytest.approx(0.5)
    table = "\n".join(aggregate.table(r))
    assert "| dio | 12 |" in table and "Pooled over the 2 scenarios" in table
