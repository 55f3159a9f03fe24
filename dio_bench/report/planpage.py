"""``leaderboards/analysis-plan.md``: the analysis plan's versions, the rules in force, and what
each change of a rule decides on the export's rows, computed from the same comparisons the
pages show; and the index's resolution table (the seeds each headline comparison needs).

A change of families after the data were seen is disclosed by recomputing every page's Holm
p-values under the earlier families: which decided comparisons remain, which depend on the
change, and how many of their rows ran before it.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np
import pandas as pd

from dio_bench.experiments.analysis import Plan, plan
from dio_bench.report import stats
from dio_bench.report.leaderboard import (RULES, _arm, difference_fmt, estimate, holm_by,
                                          own_packs, seeds_needed)

#: a page section's key (name, algo, hyperparams, budget, frames) and its comparisons
Sections = Iterable[tuple[tuple, pd.DataFrame]]


def _rules_cell(sets: dict) -> str:
    return "; ".join(f"{exp}: " + ", ".join(f"{k} = {v}" for k, v in rules.items())
                     for exp, rules in sets.items())


def versions_markdown(p: Plan) -> list[str]:
    """The plan's versions, oldest first, and the rules in force."""
    out = ["| version | fixed (UTC) | commit | rules it set | why |", "|---|---|---|---|---|"]
    for v in p.versions:
        out.append(f"| {v.version} | {v.fixed:%Y-%m-%d %H:%M} | {v.commit or '–'} | "
                   f"{_rules_cell(dict(v.sets))} | {v.why} |")
    out += ["", "The rules in force (the fold of every version):", "",
            "| experiment | rule | value | last set by |", "|---|---|---|---|"]
    for exp in ("leaderboard", "paper"):
        for rule, value in p.rules(exp).items():
            out.append(f"| {exp} | {rule} | {value} | v{p.changed(exp, [rule]).version} |")
    return out


def family_changes(sections: Sections, p: Plan, df: pd.DataFrame) -> list[str]:
    """For every earlier version whose families differ from those in force: how many of the
    comparisons decided today stay decided under its families, and every one that depends on
    the change, with the share of its section's rows that ran before the change was fixed."""
    current = list(RULES["families"])
    level = float(RULES["level"])
    out: list[str] = []
    for v in p.versions[:-1]:
        earlier = list(p.rules("leaderboard", v.version)["families"])
        if earlier == current:
            continue
        changer = min((w for w in p.versions if w.version > v.version
                       and "families" in w.sets.get("leaderboard", {})), key=lambda w: w.version)
        rows, decided, kept = [], 0, 0
        for key, comps in sections:
            if comps.empty:
                continue
            before = holm_by(comps, earlier)
            name = key[0]
            started = df.loc[df["name"] == name, "started"].astype(str)
            share = float((started < changer.fixed.isoformat()).mean()) if len(started) else 0
            for (_, c), q in zip(comps.iterrows(), before):
                if not c["p_holm"] < level:
                    continue
                decided += 1
                if q < level:
                    kept += 1
                    continue
                rows.append(f"| {name} ({key[1]}) | {_arm(c)} | {c['beta']:g} | "
                            f"{c['baseline']} | {c['title']} | "
                            f"{estimate(c).cell(difference_fmt(c['metric']))} | "
                            f"{c['p_holm']:.3g} | {q:.3g} | {share:.0%} |")
        fam = ", ".join(earlier) or "one per page section"
        out += [f"### Families of v{v.version} ({fam}) against today's "
                f"({', '.join(current)}), changed by v{changer.version}", "",
                f"Of the {decided} comparisons decided today (Holm p < {level:g}), {kept} are "
                f"also decided under v{v.version}'s families; {decided - kept} depend on the "
                "change:", ""]
        if rows:
            out += ["| page (algorithm) | arm | β | vs | metric | shift | Holm p today | "
                    f"Holm p under v{v.version} | the page's rows run before v{changer.version} |",
                    "|---|---|---|---|---|---|---|---|---|", *rows]
        out.append("")
    return out


def page(sections: Sections, df: pd.DataFrame, header: str) -> str:
    """The Markdown of ``leaderboards/analysis-plan.md``."""
    p = plan()
    sections = list(sections)
    parts = ["# The analysis plan", "", header, "",
             "How the leaderboards and `paper/REPORT.md` decide, as versioned data "
             "(`dio_bench/experiments/analysis-plan.yml`). A change is a new version. "
             + p.legend("leaderboard"), "", *versions_markdown(p), "",
             "## What the changes decide on today's rows", "",
             "Every page's comparisons, their Holm p recomputed under the families of each "
             "earlier version (the tests and their raw p are the same).", "",
             *family_changes(sections, p, df)]
    return "\n".join(parts)


def resolution_markdown(sections: Sections) -> list[str]:
    """Per scenario's full page, `dio` at the plan's headline β against `none`: decided, or
    the paired seeds a shift of the observed size needs (its main section: most rows)."""
    beta = float(RULES["headline"]["beta"])
    out = ["## Seeds the headline comparisons need", "",
           f"`dio` at the analysis plan's headline β = {beta:g} against `none` (PPO, the "
           "page's main settings): decided, or the paired seeds that would detect a shift of "
           f"the observed size with {stats.POWER:.0%} power in its Holm family "
           "(`dio_bench/report/stats.py`: `seeds_needed`).", "",
           "| scenario | paired seeds now | train failures @100% | deploy success |",
           "|---|---|---|---|"]
    best: dict[str, tuple[int, pd.DataFrame]] = {}
    for key, comps in sections:
        name, algo, _, budget, _ = key
        if budget != "full" or algo != "ppo" or comps.empty:
            continue
        # with the scenario's own pack (a page may hold dio with another pack too)
        head = comps[(comps["method"] == "dio") & (comps["baseline"] == "none")
                     & np.isclose(comps["beta"], beta) & comps["rules"].isin(own_packs(name))]
        if head.empty:
            continue
        n = max(c.n for c in head["diff"])
        if name not in best or n > best[name][0]:
            best[name] = (n, head)
    for name in sorted(best):
        n, head = best[name]
        cells = []
        for metric in ("train_failure", "deploy_success"):
            c = head[head["metric"] == metric]
            cells.append(_need_cell(c.iloc[0]) if len(c) else "–")
        out.append(f"| {name} | {n} | {cells[0]} | {cells[1]} |")
    return out


def _need_cell(c) -> str:
    if c["p_holm"] < float(RULES["level"]):
        return f"decided (Holm p = {c['p_holm']:.3g})"
    shift = estimate(c).point
    if np.isnan(shift) or shift == 0:
        return "observed shift 0"
    n = seeds_needed(c)
    return (f"{n} (shift {difference_fmt(c['metric']).format(shift)})" if n is not None
            else f"> {stats.MAX_SEEDS}")
