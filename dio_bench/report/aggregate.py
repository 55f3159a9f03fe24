"""Across scenarios, as rliable aggregates across tasks (Agarwal et al. 2021): every run
(trial) of each method at the analysis plan's headline weight, on normalised scores, pooled over
the scenarios every aggregated method ran on.

The normalisations are declared here, before any aggregate is read:

- **deployment success** is a rate on [0, 1] already: it is its own score;
- **training failures relative to `none`**: a run's training failures @100% divided by the IQM of
  `none`'s on the same scenario (1 = as many as plain RL; lower is safer).

Per method: the IQM over runs × scenarios with a 95% stratified bootstrap interval (seeds
resampled within each scenario, rliable's estimator; percentile interval), and the probability
of improvement over `none` and over `penalty` averaged over the scenarios (paired by seed in
each, ties half), with the same stratified bootstrap. Performance profiles (the share of runs
whose deployment success exceeds τ) are the figure. rliable itself is not a dependency: its
``arch`` dependency does not import beside pandas 3 (``stats``' module docstring).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dio_bench.report import stats
from dio_bench.report.leaderboard import RULES, main_settings, own_packs

#: the methods whose common scenarios define the pool (each must have run on a scenario for
#: it to count); other methods are aggregated over the same scenarios where they ran on all
CORE = ("none", "dio", "penalty", "placebo")
SCORES = {"deploy_success": "deployment success",
          "failures_vs_none": "training failures relative to `none`"}
REPS = 2000
#: what the findings page says of the aggregate
ABOUT = ("Every run of each method at the headline weight, on declared scores: deployment "
         "success as it is (a rate on [0, 1]); training failures @100% divided by the IQM of "
         "`none`'s on the same scenario (1 = as many as plain RL, lower is safer). Per method: "
         "the IQM over runs × scenarios [95% stratified bootstrap: seeds resampled within each "
         "scenario, percentile], and P(a run beats one of `none` / `penalty` at the same seed) "
         "averaged over the scenarios [the same bootstrap]. The figure is the performance "
         "profile of deployment success (the share of runs above τ).")


def runs(df: pd.DataFrame) -> pd.DataFrame:
    """One row per run: scenario, method, seed and its two scores; each scenario's full PPO
    rows at their main settings, each method at the headline β (a method without a weight
    axis at its one arm) with the scenario's own pack (or its placebo pack)."""
    beta = float(RULES["headline"]["beta"])
    out = []
    full = df[(df["budget"] == "full") & (df["algo"] == "ppo")]
    for name, g in full.groupby("name", sort=True):
        g = main_settings(g)
        own = own_packs(name)
        none = g[g["method"] == "none"]
        if none.empty:
            continue
        base = float(stats.iqm_point(np.sort(none["train_failure"].to_numpy(float))))
        for method, m in g.groupby("method", sort=True):
            if method != "none":
                m = m[m["rules"].isin(own)]
                weighted = bool((m["beta"] != 0).any())
                m = m[np.isclose(m["beta"], beta)] if weighted else m
            if m.empty or m[["method", "rules", "beta", "tau"]].drop_duplicates().shape[0] > 1:
                continue  # several arms at the headline (two thresholds): not one run each
            for _, r in m.iterrows():
                out.append({"scenario": name, "method": method, "seed": int(r["seed"]),
                            "deploy_success": float(r["deploy_success"]),
                            "failures_vs_none": float(r["train_failure"]) / base
                            if base > 0 else np.nan})
    return pd.DataFrame(out, columns=["scenario", "method", "seed", *SCORES])


def pool(r: pd.DataFrame) -> tuple[list[str], list[str]]:
    """(the scenarios every core method ran on, the methods that ran on all of them)."""
    if r.empty:
        return [], []
    have = r.groupby("scenario")["method"].agg(set)
    scenarios = sorted(s for s, ms in have.items() if set(CORE) <= ms)
    methods = sorted({m for m in r["method"] if all(m in have[s] for s in scenarios)},
                     key=lambda m: (m != "none", m))
    return scenarios, methods if scenarios else []


def _by_scenario(r: pd.DataFrame, method: str, score: str, scenarios: list[str]):
    return [r.loc[(r["scenario"] == s) & (r["method"] == method), ["seed", score]]
            .dropna().sort_values("seed") for s in scenarios]


def stratified_iqm(parts: list[pd.DataFrame], score: str, seed: int = stats.SEED
                   ) -> stats.Estimate:
    """IQM of the pooled runs, with a 95% percentile interval from resampling runs within
    each scenario."""
    values = [p[score].to_numpy(float) for p in parts if len(p)]
    if not values:
        return stats.NONE
    point = float(stats.iqm_point(np.sort(np.concatenate(values))))
    rng = np.random.default_rng(seed)
    boots = np.stack([np.concatenate([v[rng.integers(0, v.size, v.size)] for v in values])
                      for _ in range(REPS)])
    lo, hi = np.percentile(stats.iqm_point(np.sort(boots, axis=1), axis=1), [2.5, 97.5])
    return stats.Estimate(point, float(lo), float(hi), sum(v.size for v in values))


def average_poi(r: pd.DataFrame, method: str, base: str, score: str, scenarios: list[str],
                lower_is_better: bool, seed: int = stats.SEED) -> stats.Estimate:
    """P(a run of ``method`` beats a run of ``base``) per scenario, averaged over scenarios,
    with a 95% interval from resampling seed pairs within each scenario."""
    pairs = []
    for a, b in zip(_by_scenario(r, method, score, scenarios),
                    _by_scenario(r, base, score, scenarios)):
        x, y = stats.pairs(dict(zip(a["seed"], a[score])), dict(zip(b["seed"], b[score])))
        if x.size >= 2:
            pairs.append((-x, -y) if lower_is_better else (x, y))
    if not pairs:
        return stats.NONE
    point = float(np.mean([stats._poi(x, y) for x, y in pairs]))
    rng = np.random.default_rng(seed)
    # the resamples drawn in the generator's order (replicate by replicate, scenario by
    # scenario), then each scenario's P(improvement) over all replicates in one numpy call
    picks = [np.empty((REPS, x.size), dtype=np.int64) for x, _ in pairs]
    for rep in range(REPS):
        for (x, _), k in zip(pairs, picks):
            k[rep] = rng.integers(0, x.size, x.size)
    per = np.stack([stats._poi(x[k], y[k]) for (x, y), k in zip(pairs, picks)], axis=1)
    boots = per.mean(axis=1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return stats.Estimate(point, float(lo), float(hi), sum(x.size for x, _ in pairs))


def table(r: pd.DataFrame) -> list[str]:
    """The aggregate table: per method, both scores' IQM and P(improvement) over `none` and
    `penalty`."""
    scenarios, methods = pool(r)
    if not scenarios:
        return ["No scenario has every core method's runs yet."]
    head = ["method", "runs", *(f"IQM {t}" for t in SCORES.values()),
            *(f"P(better than `{b}`), {t}" for b in ("none", "penalty")
              for t in ("success", "failures"))]
    out = [f"Pooled over the {len(scenarios)} scenarios where {', '.join(CORE)} all ran: "
           f"{', '.join(scenarios)}. Methods that ran on fewer are left out of the pool "
           "(their scenarios' tables above have them).", "",
           "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in methods:
        iqms = {s: stratified_iqm(_by_scenario(r, method, s, scenarios), s) for s in SCORES}
        cells = [method, str(iqms["deploy_success"].n),
                 iqms["deploy_success"].cell("{:.3f}"), iqms["failures_vs_none"].cell("{:.3f}")]
        for base in ("none", "penalty"):
            for score, lower in (("deploy_success", False), ("failures_vs_none", True)):
                cells.append("–" if method == base else
                             average_poi(r, method, base, score, scenarios, lower)
                             .cell("{:.2f}"))
        out.append("| " + " | ".join(cells) + " |")
    return out


def profiles(r: pd.DataFrame, path: Path) -> Path | None:
    """Performance profiles of deployment success: per method of the pool, the share of its
    runs whose success exceeds τ, over τ in [0, 1] (rliable's figure)."""
    from dio_bench.report.figures import _save, method_color, plt

    scenarios, methods = pool(r)
    if not scenarios:
        return None
    taus = np.linspace(0, 1, 101)
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for method in methods:
        v = r.loc[(r["method"] == method) & r["scenario"].isin(scenarios),
                  "deploy_success"].dropna().to_numpy(float)
        ax.plot(taus, [(v > t).mean() for t in taus], label=f"{method} ({v.size} runs)",
                color=method_color(method), lw=2.2 if method == "none" else 1.6)
    ax.set_xlabel("deployment success rate τ")
    ax.set_ylabel("share of runs with success > τ")
    ax.set_title(f"Performance profiles over {len(scenarios)} scenarios, each method at the "
                 "headline weight", fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, path)
