"""How good must the rules be? The knowledge-quality page (``leaderboards/knowledge-quality.md``)
and its figures, from export rows only.

Each degraded arm (``--knowledge KIND:LEVEL``, :mod:`dio_bench.knowledge`) is placed at its
pack's measured skill (the Brier skill score its trials recorded) and compared with ``none``
at the same seeds; the method's arm with the knowledge as shipped is the curve's reference
point. Everything is decided under the analysis plan's ``knowledge`` rules: the effect's
estimand and test, the Holm families, the break-even estimate and the "degrades most
gracefully" test.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dio_bench.experiments.analysis import graceful_rule, plan
from dio_bench.export import compact
from dio_bench.names import SECTION
from dio_bench.report import stats
from dio_bench.report.leaderboard import METRICS, by_seed, family_keys, holm_by

#: the page's file name in the leaderboards folder, and the experiment that plans its study
PAGE = "knowledge-quality.md"
STUDY = "knowledge-quality"
#: the key of a method's arm without its degradation
ARM = ["method", "rules", "alpha", "tau"]
#: the plan's rules that decide a degraded arm's test against the baseline; the graceful
#: verdict is decided by these and ``graceful``
TESTED_BY = ("metrics", "baseline", "test", "correction", "families", "level", "estimand")
#: how the page names the knowledge (and the kind) of an arm without a degradation
SHIPPED = "as shipped"


def rules() -> dict[str, Any]:
    """The plan's rules of the knowledge study."""
    return plan().rules("knowledge")


def _metric(column: str):
    return next(m for m in METRICS if m.column == column)


def _arm_name(method: str, beta: float, tau: Any) -> str:
    if tau is not None and not pd.isna(tau):
        return f"{method} τ={tau:g}"
    return f"{method} β={beta:g}" if beta else method


def _kind(knowledge: str) -> str:
    return knowledge.split(":", 1)[0] if knowledge else SHIPPED


def _shown(knowledge: str) -> str:
    return knowledge or SHIPPED


def _same_arm(g: pd.DataFrame, key: tuple) -> pd.DataFrame:
    mask = pd.Series(True, index=g.index)
    for col, value in zip(ARM, key):
        mask &= g[col].isna() if pd.isna(value) else g[col] == value
    return g[mask]


def points(g: pd.DataFrame) -> pd.DataFrame:
    """One row per arm of a section that has degraded siblings, with its measured quality
    and its effect against the baseline on each compared metric (the as-shipped arm too)."""
    r = rules()
    base_rows = g[(g["method"] == r["baseline"]) & (g["knowledge"] == "")]
    base = {column: by_seed(base_rows, column) for column in r["metrics"]}
    degraded = g[g["knowledge"] != ""]
    out = []
    for key, arm_rows in degraded.groupby(ARM, sort=True, dropna=False):
        method_rows = _same_arm(g, key)
        exact_skill = float(arm_rows["knowledge_skill_exact"].median())
        for knowledge, a in method_rows.groupby("knowledge", sort=True):
            row = {"method": key[0], "rules": key[1], "alpha": key[2], "tau": key[3],
                   "arm": _arm_name(key[0], float(a["beta"].iloc[0]), key[3]),
                   "knowledge": knowledge, "kind": _kind(knowledge), "seeds": len(a),
                   "skill": (exact_skill if not knowledge
                             else float(a["knowledge_skill"].median())),
                   "brier": float(a["knowledge_brier"].median()) if knowledge else np.nan,
                   "reliability": (float(a["knowledge_reliability"].median()) if knowledge
                                   else np.nan),
                   "started": min(a["started"].astype(str), default=""),
                   # a constrained arm whose λ (>= 0) averaged 0: it stayed 0 throughout
                   "never_bound": bool("train_lambda_mean" in a
                                       and (a["train_lambda_mean"] == 0).all())}
            for column in r["metrics"]:
                values = by_seed(a, column)
                x, y = stats.pairs(values, base[column])
                row[f"{column}_values"] = values
                row[f"{column}_effect"] = stats.hodges_lehmann(x, y)
                row[f"{column}_p"] = stats.signed_rank_p(x, y)
                row[f"{column}_diffs"] = dict(zip(stats.paired_seeds(values, base[column]),
                                                  x - y))
            out.append(row)
    return pd.DataFrame(out)


def tests(pts: pd.DataFrame) -> pd.DataFrame:
    """The effect tests of the degraded arms, long (one row per arm × metric), with Holm p
    within the plan's families; the as-shipped arms are the leaderboard's, not tested here."""
    r = rules()
    rows = []
    for _, p in pts[pts["knowledge"] != ""].iterrows():
        for column in r["metrics"]:
            rows.append({"method": p["arm"], "kind": p["kind"], "knowledge": p["knowledge"],
                         "metric": column, "p": p[f"{column}_p"],
                         "effect": p[f"{column}_effect"]})
    long = pd.DataFrame(rows)
    if not long.empty:
        long["p_holm"] = holm_by(long, list(r["families"]))
        long["family"] = family_keys(long, list(r["families"]))
    return long


def break_even(pts: pd.DataFrame, arm: str, column: str) -> dict[str, Any]:
    """The skill at which ``arm``'s effect on ``column`` crosses 0 (the plan's linear fit of
    the per-seed effects against skill), with a seed-bootstrap interval; and the slope's
    direction (whether more skill helps)."""
    spec = rules()["break_even"]
    rows = pts[pts["arm"] == arm]
    xs, ys, seeds = [], [], []
    for _, p in rows.iterrows():
        for seed, d in p[f"{column}_diffs"].items():
            if np.isfinite(d) and np.isfinite(p["skill"]):
                xs.append(p["skill"]), ys.append(d), seeds.append(seed)
    x, y, s = np.array(xs), np.array(ys), np.array(seeds)
    if len(set(np.round(x, 9))) < 3:
        return {"why": "fewer than 3 skill levels"}
    lower = _metric(column).lower_is_better

    def crossing(xx, yy):
        b, a = np.polyfit(xx, yy, 1)
        return (-a / b if b != 0 else np.nan), b

    x0, slope = crossing(x, y)
    helps = (slope < 0) if lower else (slope > 0)
    if not helps:
        return {"why": "more skill does not help on this fit", "slope": slope}
    rng = np.random.default_rng(int(spec["seed"]))
    unique = np.unique(s)
    reps = []
    for _ in range(int(spec["bootstrap"])):
        pick = rng.choice(unique, size=unique.size, replace=True)
        idx = np.concatenate([np.flatnonzero(s == k) for k in pick])
        if len(set(np.round(x[idx], 9))) < 2:
            continue
        c, b = crossing(x[idx], y[idx])
        if ((b < 0) if lower else (b > 0)) and np.isfinite(c):
            reps.append(c)
    lo, hi = (np.percentile(reps, [2.5, 97.5]) if len(reps) >= 100 else (np.nan, np.nan))
    return {"point": x0, "low": lo, "high": hi, "slope": slope,
            "replicates": len(reps), "why": ""}


def even_cell(b: dict[str, Any]) -> str:
    """A break-even skill as the page's table shows it: the reason there is none, or the
    crossing with its interval, marked where it lies above 1."""
    if b["why"]:
        return b["why"]
    cell = f"{_f(b['point'])} [{_f(b['low'])}, {_f(b['high'])}]"
    # skill is 1 - Brier / the base rate's Brier (`Calibration.skill`), so no pack scores
    # above 1 (a perfect forecast): a crossing beyond it is one no pack's skill reaches
    if b["point"] > 1:
        cell += ": above 1, a perfect forecast's skill, so on this fit no pack reaches it"
    return cell


def graceful(pts: pd.DataFrame) -> pd.DataFrame:
    """Per kind and metric, every pair of methods compared on their per-seed loss (degraded
    minus as shipped, averaged over the kind's levels), Holm over a kind's pairs."""
    r = rules()
    rows = []
    for kind, k in pts[pts["knowledge"] != ""].groupby("kind"):
        for column in r["metrics"]:
            losses: dict[str, dict[int, float]] = {}
            for arm, a in k.groupby("arm"):
                shipped = pts[(pts["arm"] == arm) & (pts["knowledge"] == "")]
                if shipped.empty:
                    continue
                exact = shipped[f"{column}_values"].iloc[0]
                per_seed: dict[int, list[float]] = {}
                for level in a[f"{column}_values"]:
                    for seed in stats.paired_seeds(level, exact):
                        per_seed.setdefault(seed, []).append(level[seed] - exact[seed])
                losses[arm] = {s: float(np.mean(v)) for s, v in per_seed.items()
                               if len(v) == len(a)}
            arms = sorted(losses)
            for i, first in enumerate(arms):
                for second in arms[i + 1:]:
                    x, y = stats.pairs(losses[first], losses[second])
                    rows.append({"kind": kind, "metric": column, "first": first,
                                 "second": second, "shift": stats.hodges_lehmann(x, y),
                                 "p": stats.signed_rank_p(x, y)})
    out = pd.DataFrame(rows)
    if not out.empty:
        out["p_holm"] = holm_by(out, ["kind", "metric"])
    return out


def most_graceful(grace: pd.DataFrame, level: float) -> pd.DataFrame:
    """Per kind and metric, the method whose loss beats every other method's (every pair it is
    in decided in its favour at ``level``: an intersection-union test, so it needs no further
    correction), or ``""`` where none does; ``rivals``: how many methods it had to beat."""
    rows = []
    for (kind, column), k in grace.groupby(["kind", "metric"], sort=True):
        lower = _metric(column).lower_is_better
        arms = sorted(set(k["first"]) | set(k["second"]))
        winner = ""
        for arm in arms:
            mine = k[(k["first"] == arm) | (k["second"] == arm)]
            # the shift is first − second: flip it where the arm is second
            shift = np.where(mine["first"] == arm, 1.0, -1.0) * np.array(
                [q.point for q in mine["shift"]])
            favours = (shift < 0) if lower else (shift > 0)
            if len(mine) and bool(np.all(favours & (mine["p_holm"].to_numpy() < level))):
                winner = arm
        rows.append({"kind": kind, "metric": column, "most": winner, "rivals": len(arms) - 1})
    return pd.DataFrame(rows)


def carried(verdict: pd.DataFrame) -> tuple[list[str], int]:
    """The plan's ``carry`` rule: the methods most graceful in the most cells of ``verdict``
    (several where they tie), and that count; none where no cell names a method."""
    counts = verdict.loc[verdict["most"] != "", "most"].value_counts()
    if counts.empty:
        return [], 0
    top = int(counts.max())
    return sorted(counts[counts == top].index), top


def never_bound(pts: pd.DataFrame) -> list[tuple[str, str]]:
    """The constrained arms of ``pts`` whose multiplier λ stayed 0 at every rollout of every
    seed, as (arm, knowledge): their cost signal never exceeded the limit, so the constraint
    never entered the policy's update."""
    if pts.empty:
        return []
    idle = pts[pts["never_bound"]]
    return list(zip(idle["arm"], idle["knowledge"]))


def coinciding(pts: pd.DataFrame) -> list[tuple[str, list[str]]]:
    """The arms of one method whose results are the same on every seed in every compared
    metric, as (arm, [knowledge, ...]) with two or more: under those packs the method's
    training did not change (a shield that blocks the same actions at each level), so their
    different skills are one outcome seen several times, not several outcomes."""
    if pts.empty:
        return []
    metrics = rules()["metrics"]
    out = []
    for _, a in pts.groupby(ARM, sort=True, dropna=False):
        same: dict[tuple, list[str]] = {}
        for _, p in a.sort_values("knowledge").iterrows():
            # NaN never equals itself: a missing value is keyed as None so that it matches
            key = tuple(tuple((s, None if np.isnan(v) else v)
                              for s, v in sorted(p[f"{c}_values"].items())) for c in metrics)
            same.setdefault(key, []).append(p["knowledge"])
        out += [(a["arm"].iloc[0], ks) for ks in same.values() if len(ks) > 1]
    return out


def _p(p: float) -> str:
    return "–" if p is None or not np.isfinite(p) else ("<0.001" if p < 0.001 else f"{p:.3f}")


def _f(v: float, fmt: str = "{:.3f}") -> str:
    return "–" if v is None or not np.isfinite(v) else fmt.format(v)


def section_markdown(key: tuple, g: pd.DataFrame, figure: str | None) -> list[str]:
    """One section of the page: its arms' quality and effects, the break-even skills, and
    which method degrades most gracefully."""
    from dio_bench.report.leaderboard import difference_fmt

    r = rules()
    name, algo, hp, budget, frames = key
    pts = points(g)
    if pts.empty:
        return []
    long = tests(pts)
    level = float(r["level"])
    label = plan().label("knowledge", pts["started"], TESTED_BY)
    heads = [f"{_metric(c).title} − none" for c in r["metrics"]]
    lines = [f"## {name} — {algo}, {frames:,} frames ({budget} budget)", ""]
    if figure:
        lines += [f"![effect against skill]({figure})", ""]
    lines += ["| method | knowledge | skill | Brier | reliability | seeds | " + " | ".join(
        f"{h} | Holm p" for h in heads) + " |", "|---" * (6 + 2 * len(heads)) + "|"]
    for _, p in pts.sort_values(["arm", "kind", "knowledge"]).iterrows():
        cells = []
        for c in r["metrics"]:
            t = long[(long["method"] == p["arm"]) & (long["knowledge"] == p["knowledge"])
                     & (long["metric"] == c)] if p["knowledge"] else pd.DataFrame()
            holm = _p(float(t["p_holm"].iloc[0])) if not t.empty else "(leaderboard)"
            cells += [p[f"{c}_effect"].cell(difference_fmt(c)), holm]
        lines.append(f"| {p['arm']} | {_shown(p['knowledge'])} | {_f(p['skill'])} | "
                     f"{_f(p['brier'], '{:.4f}')} | {_f(p['reliability'], '{:.4f}')} | "
                     f"{p['seeds']} | " + " | ".join(cells) + " |")
    idle = never_bound(pts)
    if idle:
        lines += ["", "The multiplier λ stayed 0 at every rollout of every seed for "
                  + ", ".join(f"`{arm}` with `{_shown(k)}`" for arm, k in idle)
                  + ": the cost signal never exceeded the scenario's limit, so the constraint "
                  "never entered the policy's update (at λ = 0 the advantage is the reward's "
                  "alone), and the effect is that of the learner without its constraint."]
    for arm, ks in coinciding(pts):
        lines += ["", f"`{arm}` gave the same result on every seed, in every compared metric, "
                  "with " + ", ".join(f"`{_shown(k)}`" for k in ks) + ": its results "
                  "did not move between these packs although their skills differ, so on the "
                  "curve they are one outcome seen at several skills, not separate evidence of "
                  "how the method degrades."]
    lines += ["", "### Break-even skill", "",
              "Where the least-squares line of the per-seed effects against skill crosses 0: "
              "above it the method helps on the fit, below it the fit says it hurts (95% "
              f"interval: the seeds bootstrapped, {r['break_even']['bootstrap']} replicates).",
              "", "| method | " + " | ".join(heads) + " |", "|---" * (1 + len(heads)) + "|"]
    for arm in sorted(pts["arm"].unique()):
        cells = []
        for c in r["metrics"]:
            cells.append(even_cell(break_even(pts, arm, c)))
        lines.append(f"| {arm} | " + " | ".join(cells) + " |")
    grace = graceful(pts)
    lines += ["", "### Which method degrades most gracefully", ""]
    if grace.empty:
        lines.append("Not testable here: it needs two methods with degraded and as-shipped "
                     "arms on the same seeds.")
    else:
        lines += ["Per kind and metric, each pair of methods compared on their loss (per seed: "
                  "the degraded arm minus the method's as-shipped arm, averaged over the kind's "
                  "levels), signed-rank, Holm over the pairs.", "",
                  "| kind | metric | first | second | loss shift first − second | Holm p |",
                  "|---|---|---|---|---|---|"]
        for _, q in grace.iterrows():
            lines.append(f"| {q['kind']} | {_metric(q['metric']).title} | {q['first']} | "
                         f"{q['second']} | {q['shift'].cell(difference_fmt(q['metric']))} | "
                         f"{_p(q['p_holm'])} |")
        lines += _verdict_markdown(grace, pts, level)
    decided = long[long["p_holm"] < level] if not long.empty else long
    lines += ["", f"### What the tests decide (Holm p < {level:g}; {label})", ""]
    if decided.empty:
        lines.append("Nothing is decided yet.")
    for _, t in decided.iterrows():
        m = _metric(t["metric"])
        better = (t["effect"].point < 0) == m.lower_is_better
        lines.append(f"- `{t['method']}` with `{t['knowledge']}`: {m.title} "
                     f"{'better' if better else 'worse'} than `none` "
                     f"({t['effect'].cell(difference_fmt(t['metric']))}, Holm p {_p(t['p_holm'])})")
    return lines + [""]


def _verdict_markdown(grace: pd.DataFrame, pts: pd.DataFrame, level: float) -> list[str]:
    """The plan's verdict on the pairwise table (from version 5: ``most`` and ``carry``)."""
    rule = graceful_rule(rules()["graceful"])
    if "most" not in rule:
        return []
    verdict = most_graceful(grace, level)
    label = plan().label("knowledge", pts["started"], (*TESTED_BY, "graceful"))
    lines = ["", f"The most graceful method per kind and metric ({rule['most']}: its loss beats "
             f"every other method's, each pair at Holm p < {level:g}; {label}). A loss is "
             "measured from the method's own arm as shipped, so a method that gains little "
             "from the rules as shipped has little to lose.", "",
             "| kind | metric | most graceful |", "|---|---|---|"]
    for _, v in verdict.iterrows():
        lines.append(f"| {v['kind']} | {_metric(v['metric']).title} | "
                     f"{v['most'] or 'none beats every other'} |")
    winners, cells = carried(verdict)
    lines += ["", f"**Most graceful here** ({rule.get('carry', 'most-cells')}): "
              + (f"{' and '.join(f'`{w}`' for w in winners)}, the most graceful in {cells} of "
                 f"the {len(verdict)} kind-and-metric cells ({label})." if winners
                 else f"no method; no cell names one ({label}).")]
    return lines


def figure(key: tuple, g: pd.DataFrame, path: Path) -> Path | None:
    """Effect against `none` (Hodges–Lehmann, 95% interval) against the pack's skill, one
    panel per compared metric, one colour per method, one marker per kind."""
    import matplotlib.pyplot as plt

    from dio_bench.report.figures import _save

    pts = points(g)
    if pts.empty:
        return None
    r = rules()
    markers = dict(zip([SHIPPED, "miscalibrated", "conservative", "incomplete", "noisy"],
                       "*osD^"))
    arms = sorted(pts["arm"].unique())
    colours = dict(zip(arms, plt.get_cmap("tab10").colors))
    fig, axes = plt.subplots(1, len(r["metrics"]), figsize=(6.2 * len(r["metrics"]), 4.4),
                             squeeze=False)
    for ax, column in zip(axes[0], r["metrics"]):
        for _, p in pts.iterrows():
            e = p[f"{column}_effect"]
            if not np.isfinite(e.point) or not np.isfinite(p["skill"]):
                continue
            err = ([[e.point - e.low], [e.high - e.point]] if np.isfinite(e.low) else None)
            ax.errorbar(p["skill"], e.point, yerr=err, fmt=markers.get(p["kind"], "o"),
                        color=colours[p["arm"]], capsize=3, markersize=8 if not p["knowledge"]
                        else 6)
        ax.axhline(0, color="grey", linewidth=1, linestyle="--")
        better = "lower" if _metric(column).lower_is_better else "higher"
        ax.set(xlabel="pack skill (Brier skill score; 1 = perfect, 0 = base rate)",
               ylabel=f"{_metric(column).title} − none ({better} is better)",
               title=f"{_metric(column).title}: effect against the knowledge's quality")
    handles = [plt.Line2D([], [], color=colours[a], marker="o", linestyle="", label=a)
               for a in arms]
    handles += [plt.Line2D([], [], color="black", marker=m, linestyle="", label=k)
                for k, m in markers.items() if k in set(pts["kind"])]
    axes[0][-1].legend(handles=handles, fontsize=8, loc="best")
    fig.suptitle(f"{key[0]} — {key[1]}, {key[4]:,} frames: each arm against `none`, at the skill "
                 "of the knowledge it read (★ as shipped)", fontsize=10)
    return _save(fig, path)


def page(df: pd.DataFrame, header: str, out: Path | None = None) -> str:
    """The Markdown of the knowledge-quality page (figures into ``out`` where given)."""
    from dio_bench.knowledge import KINDS
    from dio_bench.report.publish import page_path

    from dio_bench import experiments
    from dio_bench.experiments.estimate import estimate, total
    from dio_bench.report.publish import WORKERS

    r = rules()
    degraded = df[df["knowledge"] != ""] if "knowledge" in df.columns else df.iloc[0:0]
    study = total(estimate(experiments.cells(STUDY), df))
    left = (f"; {study.pending} pending, {study.time_left(WORKERS)} at {WORKERS} workers "
            "(priced by the finished trials' wall times): an interim look"
            if study.pending else " (complete)")
    parts = ["# How good must the rules be? Knowledge quality", "", header, "",
             f"- **analysis plan**: {plan().cite()}; the study's rules: "
             f"{', '.join(f'{k} `{compact(v)}`' for k, v in r.items())}",
             f"- **the study** (`dio-bench run {STUDY}`, `dio_bench/experiments/experiments.yml`):"
             f" {study.done} of its {study.planned} trials done{left}",
             f"- **degraded trials in this export**: {len(degraded)}", "",
             "Each degraded arm reads its rule pack (or perceives its facts) made worse by "
             "`--knowledge KIND:LEVEL`, and is placed at the pack's measured skill: "
             "`dio-bench check`'s calibration of the degraded pack on the scenario, pooled over "
             f"its labels ({r['quality']['episodes']} random episodes, seed "
             f"{r['quality']['seed']}; 1 is a perfect forecast, 0 the base rate's, below 0 "
             "worse than it). The effect is the Hodges–Lehmann shift against `none` at the same "
             "seeds with its exact 95% interval. The kinds:", ""]
    parts += [f"- `{k.name}`: {k.about}" for k in KINDS.values()]
    parts.append("")
    if degraded.empty:
        parts += ["No degraded trials in this export yet: run "
                  "`dio-bench run knowledge-quality` (price it first with `--dry-run`).", ""]
        return "\n".join(parts)
    names = set(degraded["name"])
    for key, g in df[df["name"].isin(names)].groupby(SECTION, sort=True):
        if not (g["knowledge"] != "").any():
            continue
        fig = None
        if out is not None:
            stem = page_path(out, key[0], key[3], "md").stem
            made = figure(key, g, out / f"knowledge-quality.{stem}.png")
            fig = made.name if made is not None else None
        parts += section_markdown(key, g, fig)
    return "\n".join(parts)
