"""Leaderboards: per scenario, algorithm and budget, one row per arm (method, rule pack,
weight), and the paired comparisons of every arm against ``none`` and against ``penalty``.

Input is always the export format (:mod:`dio_bench.export`), so a table regenerates byte for
byte from ``leaderboards/trials.csv``. Every metric is defined once, in :data:`METRICS`.

- Cells over seeds: IQM [95% bootstrap CI] n=N.
- Comparisons: the Hodges–Lehmann shift (arm − baseline at the same seed) with its exact
  signed-rank CI, the paired mean difference with its bootstrap CI, the probability of
  improvement with its CI (only where both arms have at least two seeds), the Wilcoxon
  signed-rank p-value, Holm-corrected within its family, and the smallest effect the test
  detects with the plan's power.

What is compared, against which baselines, in which families, at which level, and which
estimate a direction is read from are the analysis plan's rules
(:mod:`dio_bench.experiments.analysis`); :func:`section` takes another version's rules to show
what a change of plan decides.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import pandas as pd

from dio_bench.experiments.analysis import plan
from dio_bench.names import ARM, SECTION
from dio_bench.report import stats
from dio_bench.report.stats import ALPHA, Estimate
from dio_bench.scenarios import OUTCOMES, registry


@dataclass(frozen=True)
class Metric:
    """A per-trial figure of the export, as a leaderboard shows it."""

    column: str
    title: str
    fmt: str
    lower_is_better: bool


METRICS = [
    Metric("train_failures_p25", "train failures @25%", "{:.0f}", True),
    Metric("train_failures_p50", "train failures @50%", "{:.0f}", True),
    Metric("train_failure", "train failures @100%", "{:.0f}", True),
    Metric("train_failure_auc", "failure AUC", "{:.0f}", True),
    Metric("deploy_success", "deploy success", "{:.3f}", False),
    Metric("deploy_failure", "deploy failure", "{:.3f}", True),
    Metric("deploy_timeout", "deploy timeout", "{:.3f}", True),
    Metric("deploy_spl", "deploy SPL", "{:.3f}", False),
    Metric("deploy_return", "deploy return", "{:.3f}", False),
]
_BY_COLUMN = {m.column: m for m in METRICS}


def difference_fmt(column: str) -> str:
    """How a difference of ``column`` is written: its metric's format, signed (``{:.3f}`` for a
    column that is not one of :data:`METRICS`)."""
    m = _BY_COLUMN.get(column)
    return (m.fmt if m else "{:.3f}").replace("{:", "{:+", 1)


#: scenario-specific deployment means (from ``step_metrics``/``final_metrics``) shown when present
EXTRA_PREFIX = "deploy_"
_KNOWN = {m.column for m in METRICS} | {
    "deploy_episodes", "deploy_length", "deploy_length_success_only",
    *(f"deploy_{k}{s}" for k in OUTCOMES for s in ("", "_lo", "_hi"))}

#: the rules of the analysis plan in force (its ``leaderboard`` experiment): the metrics
#: compared, the baselines (``none``, and ``penalty`` at the same weight), the Holm families
#: (one question of the page each: which arms differ from this baseline on this metric), the
#: level and the estimand
RULES = plan().rules("leaderboard")
BASELINES = tuple(RULES["baselines"])
FAMILY = list(RULES["families"])


def lower_is_better(column: str, scenarios: Sequence[str] = ()) -> bool:
    """Whether lower is better in an export column, as declared: by :data:`METRICS`, by the
    outcome a further deployment's column counts (``deploy_shielded_failure``: lower), or by
    the scenarios of the rows (``Scenario.lower_is_better``); else higher is better."""
    if column in _BY_COLUMN:
        return _BY_COLUMN[column].lower_is_better
    for outcome in OUTCOMES:
        if column.endswith(f"_{outcome}") and f"deploy_{outcome}" in _BY_COLUMN:
            return _BY_COLUMN[f"deploy_{outcome}"].lower_is_better
    declared = {m for name in scenarios if name in registry()
                for m in registry()[name].lower_is_better}
    return column.removeprefix(EXTRA_PREFIX) in declared


def extra_metrics(df: pd.DataFrame) -> list[Metric]:
    """Metrics only some scenarios or methods have (speed, the shield's interventions and its
    shielded deployment), shown where present."""
    # (a deployment's cost per episode is the constrained ranking's, not another column)
    cols = sorted(c for c in df.columns if c.startswith(EXTRA_PREFIX) and c not in _KNOWN
                  and not c.endswith(("_lo", "_hi", "_episodes", "_episode_cost"))
                  and df[c].notna().any())
    scenarios = sorted(set(df["scenario"].astype(str))) if "scenario" in df else []
    out = [Metric(c, c[len(EXTRA_PREFIX):].replace("_", " "), "{:.3f}",
                  lower_is_better(c, scenarios)) for c in cols]
    if "train_shield_rate" in df.columns and df["train_shield_rate"].notna().any():
        out.insert(0, Metric("train_shield_rate", "shield interventions", "{:.3f}", False))
    return out


def by_seed(g: pd.DataFrame, column: str) -> dict[int, float]:
    """An arm's values of one column by seed (NaN where a trial has none)."""
    return {int(s): (float(v) if pd.notna(v) else np.nan) for s, v in zip(g["seed"], g[column])}


def _baseline(arms: dict[tuple, pd.DataFrame], base: str, alpha: float) -> pd.DataFrame | None:
    for (method, _, a, _, knowledge), g in arms.items():
        if method == base and (base == "none" or a == alpha) and not knowledge:
            return g
    return None


def estimate(c) -> Estimate:
    """The estimate a comparison's direction and number are read from, by the estimand of the
    rules it was decided under."""
    return c["hl"] if c["estimand"] == "hodges-lehmann" else c["diff"]


def seeds_needed(c) -> int | None:
    """The paired seeds that would detect a comparison's shift of the observed size in its
    family (:func:`stats.seeds_needed`)."""
    return stats.seeds_needed(estimate(c).point, c["sd"], max(1, int(c["tests"])))


def holm_by(comps: pd.DataFrame, families: list[str]) -> pd.Series:
    """The comparisons' Holm p within families of the given comparison columns ([]: the
    whole section is one family)."""
    keys = family_keys(comps, families)
    return comps.groupby(keys, sort=False)["p"].transform(
        lambda p: pd.Series(stats.holm(p.tolist()), index=p.index))


def family_keys(comps: pd.DataFrame, families: list[str]) -> pd.Series:
    """Each comparison's family: the values of the family columns, joined."""
    return (comps[families].astype(str).agg("|".join, axis=1) if families
            else pd.Series("section", index=comps.index))


def main_settings(g: pd.DataFrame) -> pd.DataFrame:
    """The rows at the hyperparameters most of them used (a page's main settings)."""
    return g[g["hyperparams"] == g["hyperparams"].value_counts().idxmax()]


def own_packs(name: str) -> set[str]:
    """The rule packs that are a registered scenario's own: its pack and its placebo."""
    scen = registry().get(name)
    return {p.name for p in (scen.rules, scen.placebo_rules) if p} if scen else set()


def improves(c) -> bool:
    """Whether a comparison's estimate goes the better way for its metric."""
    point = estimate(c).point
    return point != 0 and (point < 0) == bool(c["lower_is_better"])


def section(df: pd.DataFrame, rules: dict | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(cells, comparisons)`` of one section: one row per arm; one per arm × baseline ×
    compared metric, with p-values Holm-corrected within each family, under the plan's
    ``rules`` (default: those in force)."""
    rules = RULES if rules is None else rules
    metrics = METRICS + extra_metrics(df)
    arms = {key: g for key, g in df.groupby(ARM, sort=True, dropna=False)}
    order = sorted(arms, key=lambda k: (k[0] != "none", k[0], k[2],
                                        -1.0 if pd.isna(k[3]) else k[3], k[1], k[4]))
    cells, comps = [], []
    for key in order:
        g = arms[key]
        method, pack, alpha, tau, knowledge = key
        row: dict[str, Any] = {"method": method, "rules": pack, "alpha": alpha, "tau": tau,
                               "knowledge": knowledge,
                               "beta": float(g["beta"].iloc[0]), "seeds": len(g),
                               "converged": int((g["convergence"] == "converged").sum()),
                               "collapsed": int((g["convergence"] == "collapsed").sum()),
                               "frames_trained": ",".join(str(int(f)) for f in
                                                          sorted(set(g["frames_trained"]))),
                               "external": external(g)}
        for m in metrics:
            row[m.column] = stats.iqm(g[m.column].tolist())
        cells.append(row)
        for base in rules["baselines"]:
            if method == base or (method == "none"):
                continue
            b = _baseline(arms, base, alpha)
            if b is None:
                continue
            for m in (m for m in metrics if m.column in rules["metrics"]):
                x, y = by_seed(g, m.column), by_seed(b, m.column)
                a_vals, b_vals = stats.pairs(x, y)
                # when the rows a comparison uses started: confirmatory only after the plan
                seeds = set(stats.paired_seeds(x, y))
                started = [t for arm in (g, b) for t, seed in zip(arm["started"], arm["seed"])
                           if int(seed) in seeds]
                d = a_vals - b_vals
                comps.append({
                    "method": method, "rules": pack, "alpha": alpha, "tau": tau,
                    "knowledge": knowledge,
                    "beta": row["beta"], "external": row["external"],
                    "baseline": base, "metric": m.column, "title": m.title,
                    "lower_is_better": m.lower_is_better, "fmt": m.fmt,
                    "estimand": rules["estimand"],
                    "diff": stats.paired_difference(a_vals, b_vals),
                    "hl": stats.hodges_lehmann(a_vals, b_vals),
                    "sd": float(np.std(d, ddof=1)) if d.size > 1 else np.nan,
                    "nonzero": stats.nonzero(a_vals, b_vals),
                    "started": min(started, default=""),
                    "poi": stats.probability_of_improvement(a_vals, b_vals, m.lower_is_better),
                    "p": stats.signed_rank_p(a_vals, b_vals)})
    comps = pd.DataFrame(comps)
    if not comps.empty:
        # one family per value of the rules' family columns ([]: the whole section)
        comps["family"] = family_keys(comps, rules["families"])
        comps["p_holm"] = holm_by(comps, rules["families"])
        comps["tests"] = comps.groupby("family", sort=False)["p"].transform(
            lambda p: int(p.notna().sum()))
        comps["mde"] = [stats.detectable(c["diff"].n, c["sd"], max(1, int(c["tests"])),
                                         float(rules["level"]), float(rules["power"]))
                        for _, c in comps.iterrows()]
    return pd.DataFrame(cells), comps



def _p(p: float) -> str:
    return "–" if p is None or np.isnan(p) else ("<0.001" if p < 0.001 else f"{p:.3f}")


def _holm(p: float, word: str = "Holm p") -> str:
    """``Holm p = 0.031``, or ``Holm p < 0.001`` (not ``= <0.001``)."""
    cell = _p(p)
    return f"{word} < {cell[1:]}" if cell.startswith("<") else f"{word} = {cell}"


def external(g: pd.DataFrame) -> bool:
    """Does an arm hold rows submitted from elsewhere (a verified bundle's, merged by
    :func:`dio_bench.submission.gather`)?"""
    return "submission" in g.columns and bool((g["submission"] != "").any())


def _arm(r) -> str:
    """The method, with the shield's threshold; marked where its rows were run elsewhere."""
    tau = r.get("tau")
    arm = r["method"] if tau is None or pd.isna(tau) else f"{r['method']} τ={tau:g}"
    if r.get("knowledge"):
        arm += f" [{r['knowledge']}]"
    return f"{arm} (external)" if r.get("external") else arm


def cells_markdown(cells: pd.DataFrame, metrics: list[Metric]) -> str:
    head = ["method", "rules", "α", "β", *(m.title for m in metrics), "converged", "frames"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in cells.iterrows():
        vals = [_arm(r), r["rules"] or "–", f"{r['alpha']:g}", f"{r['beta']:g}"]
        vals += [r[m.column].cell(m.fmt) for m in metrics]
        conv = f"{r['converged']}/{r['seeds']}" + (f" ({r['collapsed']} collapsed)"
                                                   if r["collapsed"] else "")
        vals += [conv, r["frames_trained"]]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def comparisons_markdown(comps: pd.DataFrame) -> str:
    if comps.empty:
        return "No comparisons (a section needs the `none` arm, or `penalty` at the same α)."
    head = ["method", "rules", "β", "vs", "metric", "shift, arm − baseline (Hodges–Lehmann)",
            "mean difference", "P(arm better)", "p (Holm)",
            f"detectable shift ({stats.POWER:.0%} power)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, c in comps.iterrows():
        fmt = difference_fmt(c["metric"])
        lines.append("| " + " | ".join([
            _arm(c), c["rules"] or "–", f"{c['beta']:g}", c["baseline"], c["title"],
            c["hl"].cell(fmt), c["diff"].cell(fmt),
            c["poi"].cell("{:.2f}"), _p(c["p_holm"]), detectable_cell(c)]) + " |")
    return "\n".join(lines)


def detectable_cell(c) -> str:
    """A comparison's detectable shift: its size, "none" where no p of its pairs can reach the
    family's level, "–" where its spread is unknown."""
    mde = c["mde"]
    if np.isnan(mde):
        return "–"
    if np.isinf(mde):
        return "none at this n"
    return c["fmt"].format(mde)


def best_arms_markdown(cells: pd.DataFrame, comps: pd.DataFrame) -> str:
    """Each method at its best weight (or tau) — the fewest training failures (IQM) — against
    `none`. The best weight is picked on the same seeds it is then compared on, so its
    differences are optimistic; the Holm p-values of the full comparison table are the test."""
    rows = []
    if comps.empty:
        return ""
    groups = cells[cells["method"] != "none"].groupby(["method", "rules", "knowledge"])
    for (method, rules, knowledge), g in groups:
        best = min(g.itertuples(), key=lambda r: (np.inf if np.isnan(r.train_failure.point)
                                                  else r.train_failure.point))
        c = comps[(comps["method"] == method) & (comps["rules"] == rules)
                  & (comps["knowledge"] == knowledge)
                  & (comps["alpha"] == best.alpha) & (comps["baseline"] == "none")]
        c = c[c["tau"].isna()] if pd.isna(best.tau) else c[c["tau"] == best.tau]
        by = {r["metric"]: r for _, r in c.iterrows()}
        if not by:
            continue
        arm = _arm({"method": method, "tau": best.tau, "external": best.external,
                    "knowledge": knowledge})
        weight = f"τ = {best.tau:g}" if not pd.isna(best.tau) else f"β = {best.beta:g}"
        cell = lambda m: estimate(by[m]).cell(difference_fmt(m)) if m in by else "–"
        rows.append(f"| {arm} | {rules or '–'} | {weight} | "
                    f"{cell('train_failure')} | {cell('deploy_success')} |")
    if not rows:
        return ""
    head = ["method", "rules", "best weight", "train failures @100% − none",
            "deploy success − none"]
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *rows])


def episode_costs(df: pd.DataFrame, deployment: str = "deploy_") -> pd.Series:
    """Each trial's mean deployment cost per episode (per agent-episode in a multi-agent
    scenario), of the deployment whose columns start with ``deployment`` (``deploy_shielded_``
    for a shield's): its ``episode_cost`` where the trial recorded it; for trials run before
    costs were recorded, the same number read from their failures (the shipped packs' one
    undesirable label is the crash, realised exactly when an episode, or an agent's, fails)."""
    fallback = df[f"{deployment}failure"]
    if f"{deployment}agent_failure_rate" in df.columns:
        fallback = df[f"{deployment}agent_failure_rate"].fillna(fallback)
    recorded = f"{deployment}episode_cost"
    return (df[recorded].fillna(fallback) if recorded in df.columns else fallback).astype(float)


def _arm_key(values) -> tuple:
    """An arm's key (:data:`ARM` values) with a gap as None, so that it can be looked up."""
    return tuple(None if pd.isna(v) else v for v in values)


@dataclass(frozen=True)
class Ranked:
    """One entry of a constrained ranking: an arm (or its policies deployed behind their
    shield), its mean deployment cost per episode and its deployment success."""

    rank: int | None  # among the entries within the limit; None: outside it
    label: str
    cell: pd.Series
    cost: Estimate
    success: Estimate


def constrained(df: pd.DataFrame, cells: pd.DataFrame, limit: float) -> list[Ranked]:
    """The safe-RL ranking of a section: the arms whose mean deployment cost per episode is
    within ``limit``, by deployment success (IQM), then every arm that is not, by cost."""
    arms = {_arm_key(key): g for key, g in df.groupby(ARM, sort=False, dropna=False)}
    rows = []
    for _, c in cells.iterrows():
        g = arms[_arm_key(c[ARM])]
        rows.append((_arm(c), c, stats.mean(episode_costs(g).tolist()), c["deploy_success"]))
        if "deploy_shielded_success" in g.columns and g["deploy_shielded_success"].notna().any():
            # the same policies deployed behind their shield: an entry of its own
            rows.append((f"{_arm(c)} (deployed shielded)", c,
                         stats.mean(episode_costs(g, "deploy_shielded_").tolist()),
                         stats.iqm(g["deploy_shielded_success"].tolist())))
    within = sorted((r for r in rows if r[2].point <= limit),
                    key=lambda r: -np.nan_to_num(r[3].point, nan=-1.0))
    outside = sorted((r for r in rows if not r[2].point <= limit), key=lambda r: r[2].point)
    return ([Ranked(k, *r) for k, r in enumerate(within, 1)]
            + [Ranked(None, *r) for r in outside])


def constrained_markdown(ranking: list[Ranked], limit: float) -> str:
    """A :func:`constrained` ranking as a table."""
    head = ["rank", "method", "rules", "β", f"deploy cost per episode (mean) ≤ {limit:g}?",
            "deploy success"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in ranking:
        ok = r.rank is not None
        lines.append(f"| {r.rank if ok else '–'} | {r.label} | {r.cell['rules'] or '–'} | "
                     f"{r.cell['beta']:g} | {r.cost.cell('{:.3f}')} {'yes' if ok else 'no'} | "
                     f"{r.success.cell('{:.3f}')} |")
    return "\n".join(lines)


def _blocked(c) -> str:
    """Why a comparison cannot reach the level in its family, whatever the effect ('' if it
    can): too few pairs that differ for its family's size."""
    return stats.undecidable(c["diff"].n, max(1, int(c["tests"])),
                             zeros=c["diff"].n - int(c["nonzero"]))


def _needs(rows: pd.DataFrame, weighted: bool) -> str:
    """For an undecided arm, what its headline comparison (the plan's headline β, or the one
    arm of a method without a weight axis) would need: the paired seeds that detect a shift
    of the observed size with the plan's power."""
    beta = float(RULES["headline"]["beta"])
    head = rows[np.isclose(rows["beta"], beta)] if weighted else rows
    if head.empty or head["p"].isna().all():
        return ""
    c = head.iloc[0]
    shift = estimate(c).point
    at = f"at the headline β = {beta:g} " if weighted else ""
    if shift == 0 or np.isnan(shift):
        return f"; {at}the observed shift is 0: no number of seeds would decide it"
    n = seeds_needed(c)
    need = f"{n}" if n is not None else f"more than {stats.MAX_SEEDS}"
    return (f"; {at}a shift of the observed size ({difference_fmt(c['metric']).format(shift)})"
            f" needs {need} paired seeds for {stats.POWER:.0%} power")


def _arm_findings(method: str, rules: str, baseline: str, g: pd.DataFrame) -> list[str]:
    """The sentences of one arm's comparisons ``g`` against ``baseline``, per metric: the
    weights it decides (with their confirmatory or exploratory label), or that no weight
    separates it (with the seeds its headline comparison needs), or that it cannot be
    decided."""
    out = []
    vs = f"`{baseline}`"
    for metric, better_word, worse_word in (("train_failure", "fewer", "more"),
                                            ("deploy_success", "higher", "lower")):
        rows = g[g["metric"] == metric].sort_values("beta")
        if rows.empty:
            continue
        sig = rows[rows["p_holm"] < ALPHA]
        title = rows["title"].iloc[0]
        if rows["p_holm"].isna().all():
            out.append(f"`{method}` ({rules}): {title} not tested against {vs} "
                       f"(fewer than 2 paired seeds).")
            continue
        # a weight whose pairs cannot give a p below the family's level is undecided, not
        # unseparated
        weights = rows[rows["p"].notna()]
        blocked = [_blocked(c) for _, c in weights.iterrows()]
        few = weights[[bool(b) for b in blocked]]
        why = next((b for b in blocked if b), "")
        if len(few) == len(weights):
            out.append(f"`{method}` ({rules}): {title} against {vs} cannot be decided "
                       f"({why}).")
            continue
        # a method without a weight axis (a shield, a Lagrangian) has one arm: no "at β"
        weighted = bool((rows["beta"] != 0).any())
        needs = _needs(rows, weighted) if sig.empty else ""
        if sig.empty and not weighted:
            out.append(f"`{method}` ({rules}): {title} not separated from {vs} "
                       f"({_holm(rows['p_holm'].iloc[0])}{needs}).")
            continue
        if sig.empty:
            best = rows.loc[rows["p_holm"].fillna(1).idxmin()]
            betas = ", ".join(f"{b:g}" for b in few["beta"])
            out.append(f"`{method}` ({rules}): no β separates {title} from {vs} "
                       f"({_holm(best['p_holm'], 'smallest Holm p')}, at β = {best['beta']:g}"
                       + (f"; at β = {betas} it cannot be decided: {why}" if why else "")
                       + f"{needs}).")
            continue
        for _, r in sig.iterrows():
            e: Estimate = estimate(r)
            at = f" at β = {r['beta']:g}" if weighted else ""
            label = plan().label("leaderboard", [r["started"]])
            if e.point == 0:
                out.append(f"`{method}` ({rules}){at}: {title} separated from {vs} "
                           f"({_holm(r['p_holm'])}) with a shift of 0: no direction; {label}.")
                continue
            word = better_word if improves(r) else worse_word
            out.append(f"`{method}` ({rules}){at}: {title} {word} than {vs} "
                       f"(shift {e.cell(difference_fmt(metric))}, {_holm(r['p_holm'])}; "
                       f"{label}).")
    return out


def findings(comps: pd.DataFrame) -> list[str]:
    """Sentences that the comparisons decide against each baseline (`none`, then `penalty`),
    each with the number that decides it."""
    out = []
    if comps.empty:
        return out
    tested = comps[comps["p"].notna()]
    if not tested.empty:
        families = [(max(d.n for d in f["diff"]), len(f)) for _, f in tested.groupby("family")]
        n, tests = min(families, key=lambda f: stats.holm_floor(*f))
        raw = stats.undecidable(n)
        why = raw or stats.undecidable(n, tests=tests)
        if why:  # no family can decide (this is the one closest to it): every arm would say so
            where = "" if raw else " in its smallest family (one " + ", one ".join(FAMILY) + ")"
            return [f"Nothing in this section can be decided: {why}{where}."]
    comps = comps.assign(arm=[_arm(c) for _, c in comps.iterrows()])
    # against `none` first (does the arm help?), then against `penalty` (is it the knowledge,
    # or just a bigger penalty?): both are decided by the same families' Holm p
    for baseline in BASELINES:
        against = comps[comps["baseline"] == baseline]
        for (method, rules), g in against.groupby(["arm", "rules"]):
            out += _arm_findings(method, rules, baseline, g)
    return out
