"""``leaderboards/FINDINGS.md``: what the runs decide, one table per scenario, generated from
the same comparisons the pages show (nothing here is written by hand).

Each scenario's table holds every method at the analysis plan's headline weight (a method
without a weight axis at its one arm) against ``none``, on the plan's compared metrics: the
Hodges–Lehmann shift with its interval where one is shown, and what the Holm-corrected test
decides (with its confirmatory or exploratory label), or why it does not and how many paired
seeds would. Below them, the paper's §7 claims as ``paper/REPORT.md`` decides them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from dio_bench import experiments
from dio_bench.experiments.analysis import plan
from dio_bench.report import aggregate, stats
from dio_bench.report.leaderboard import (METRICS, RULES, _arm, _blocked, _holm,
                                          difference_fmt, estimate, improves, own_packs,
                                          seeds_needed)
from dio_bench.scenarios import registry

#: a page section's key (name, algo, hyperparams, budget, frames) and its comparisons
Sections = Iterable[tuple[tuple, pd.DataFrame]]
WORDS = {"train_failure": ("fewer", "more"), "deploy_success": ("higher", "lower")}


def _cell(c) -> str:
    """What one comparison says, in a table cell."""
    shift = estimate(c)
    number = shift.cell(difference_fmt(c["metric"]))
    if c["p_holm"] < float(RULES["level"]):
        if shift.point == 0:
            return f"separated, shift 0 ({_holm(c['p_holm'])})"
        better, worse = WORDS.get(c["metric"], ("better", "worse"))
        word = better if improves(c) else worse
        return (f"**{word}**: {number}, {_holm(c['p_holm'])} "
                f"({plan().label('leaderboard', [c['started']])})")
    blocked = _blocked(c)
    if blocked:
        return f"cannot be decided: {number} ({blocked})"
    need = seeds_needed(c)
    seeds = (f"{need} paired seeds would detect this shift" if need is not None
             else f"more than {stats.MAX_SEEDS} paired seeds would detect this shift (by "
                  "the sd of its differences: conservative where a seed collapsed)")
    return f"not separated: {number}, {_holm(c['p_holm'])}; {seeds}"


def _main_sections(sections: Sections) -> dict[str, tuple[tuple, pd.DataFrame]]:
    """Per scenario, the key and comparisons of its full PPO section with the most paired
    seeds."""
    best: dict[str, tuple[int, tuple, pd.DataFrame]] = {}
    for key, comps in sections:
        name, algo, _, budget, _ = key
        if budget != "full" or algo != "ppo" or comps.empty:
            continue
        n = max(c.n for c in comps["diff"])
        if name not in best or n > best[name][0]:
            best[name] = (n, key, comps)
    return {name: (key, comps) for name, (_, key, comps) in sorted(best.items())}


def _planned_seeds(name: str) -> int | None:
    """The seeds per arm of registered scenario ``name``'s full leaderboard (None: not one):
    an arm with fewer is an interim look."""
    scenario = registry().get(name)
    return experiments.budgets(scenario)["full"].seeds if scenario else None


def _ordinal(k: int) -> str:
    return f"{k}{'th' if 10 <= k % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(k % 10, 'th')}"


def _and(words: list[str]) -> str:
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


def _places(best: dict[str, int | None]) -> str:
    """Where one method stands on each scenario (short names): its best rank within the
    limit, or outside it, grouped: "1st on sparse and intermediate, outside the limit on
    dense"."""
    by_rank: dict[int | None, list[str]] = {}
    for name, rank in best.items():
        by_rank.setdefault(rank, []).append(name)
    ranked = [f"{_ordinal(k)} on {_and(by_rank[k])}"
              for k in sorted(k for k in by_rank if k is not None)]
    if None in by_rank:
        ranked.append(f"outside the limit on {_and(by_rank[None])}")
    return ", ".join(ranked)


STANDINGS = ("Per family, where `dio` (its best weight) and each of the field's baselines "
             "stand in the constrained ranking of every scenario's page (its full PPO "
             "section): the rank among the entries within the scenario's cost limit, by "
             "deployment success, or outside it.")


def standings(sections: Sections, rankings: dict, baselines: Sequence[str]) -> list[str]:
    """One line per family: where ``dio`` and each of ``baselines`` stand in the constrained
    rankings (``rankings``: per section key) of the family's scenarios, on the scenarios where
    a baseline ran; the other scenarios are named as not run against them."""
    families: dict[str, list[tuple[str, list]]] = {}
    for name, (key, _) in _main_sections(sections).items():
        if key in rankings:
            scenario = registry().get(name)
            family = scenario.family if scenario else name
            families.setdefault(family, []).append((name, rankings[key]))
    lines = []
    for family, scenarios in sorted(families.items()):
        short = {name: name.removeprefix(f"{family}-") for name, _ in scenarios}

        def best(method: str, ranking: list) -> tuple[bool, int | None]:
            ranks = [r.rank for r in ranking
                     if r.cell["method"] == method and not r.cell.get("external")]
            within = [k for k in ranks if k is not None]
            return bool(ranks), min(within) if within else None

        met = [(n, g) for n, g in scenarios if any(best(b, g)[0] for b in baselines)]
        shown = met or scenarios
        planned_seeds = {n: _planned_seeds(n) for n, _ in shown}
        parts, interim = [], []
        for method in ("dio", *baselines):
            ran = {short[n]: best(method, g) for n, g in shown}
            ran = {n: rank for n, (present, rank) in ran.items() if present}
            if ran:
                parts.append(f"`{method}` {_places(ran)}")
            for n, g in shown:
                planned = planned_seeds[n]
                seeds = [int(r.cell["seeds"]) for r in g
                         if r.cell["method"] == method and "seeds" in r.cell]
                if planned and seeds and max(seeds) < planned:
                    interim.append(f"`{method}` on {short[n]} ({max(seeds)} of {planned} seeds)")
        # who leads where dio does not
        leaders: dict[str | None, list[str]] = {}
        for n, g in shown:
            first = next((r for r in g if r.rank == 1), None)
            if first is None or first.cell["method"] != "dio":
                leaders.setdefault(first and first.label, []).append(short[n])
        parts += [f"1st on {_and(names)}: `{label}`" if label is not None
                  else f"no entry within the limit on {_and(names)}"
                  for label, names in leaders.items()]
        if interim:
            parts.append("interim: " + ", ".join(interim))
        rest = [short[n] for n, _ in scenarios if n not in dict(met)]
        line = f"- **{family}**: " + "; ".join(parts)
        if not met:
            line += "; the baselines have not run on its scenarios yet"
        elif rest:
            line += f"; the baselines have not run on {_and(rest)} yet"
        lines.append(line + ".")
    return lines


def scenario_table(comps: pd.DataFrame) -> list[str]:
    """One row per method at the headline weight (or its one arm) against ``none``."""
    metrics = [m for m in METRICS if m.column in RULES["metrics"]]
    head = _headline(comps)
    lines = ["| method | rules | weight | " + " | ".join(f"{m.title} − `none`" for m in metrics)
             + " |", "|---|---|---|" + "---|" * len(metrics)]
    for (arm, rules, b), g in head.groupby([_labels(head), "rules", "beta"],
                                           sort=True):
        by = {c["metric"]: c for _, c in g.iterrows()}
        cells = [_cell(by[m.column]) if m.column in by else "–" for m in metrics]
        weight = f"β = {b:g}" if b != 0 else "–"
        lines.append(f"| {arm} | {rules or '–'} | {weight} | " + " | ".join(cells) + " |")
    return lines


def _headline(comps: pd.DataFrame) -> pd.DataFrame:
    """The comparisons against ``none`` of each method at the headline weight (a method
    without a weight axis at its one arm)."""
    beta = float(RULES["headline"]["beta"])
    vs = comps[comps["baseline"] == "none"]
    weighted = vs.groupby("method")["beta"].transform(lambda b: bool((b != 0).any()))
    return vs[np.where(weighted, np.isclose(vs["beta"], beta), True)]


def _labels(comps: pd.DataFrame) -> pd.Series:
    """Each comparison's arm as the tables name it (an empty frame: an empty column)."""
    return pd.Series([_arm(r) for _, r in comps.iterrows()], index=comps.index, dtype=object)


def _mark(c) -> str:
    """▲ decided better, ▼ decided worse, nothing where the test does not decide."""
    if not c["p_holm"] < float(RULES["level"]) or estimate(c).point == 0:
        return ""
    return " ▲" if improves(c) else " ▼"


def cross_table(sections: Sections, df: pd.DataFrame) -> list[str]:
    """Methods (rows) × scenarios (columns): each method at the headline weight against
    `none`, its training-failure and deployment-success shifts (Hodges–Lehmann) marked where
    the Holm-corrected test decides them, and its rank by deployment success (IQM over
    seeds) among the scenario's headline arms and `none`."""
    main = _main_sections(sections)
    cells: dict[tuple[str, str], str] = {}
    for name, (_, comps) in main.items():
        head = _headline(comps)
        g = df[(df["name"] == name) & (df["budget"] == "full") & (df["algo"] == "ppo")]
        success = {"none": stats.iqm(g.loc[g["method"] == "none", "deploy_success"]).point}
        shifts: dict[str, str] = {}
        own = own_packs(name)
        for (arm, rules, beta), h in head.groupby([_labels(head), "rules", "beta"], sort=True):
            # another pack than the scenario's own (or its placebo) is an arm of its own row
            arm = arm if rules in own else f"{arm} ({rules})"
            by = {c["metric"]: c for _, c in h.iterrows()}
            rows = g[(g["method"] == h["method"].iloc[0]) & (g["rules"] == rules)
                     & np.isclose(g["beta"], beta)]
            success[arm] = stats.iqm(rows["deploy_success"]).point
            shifts[arm] = " / ".join(
                estimate(by[m]).cell(difference_fmt(m)) + _mark(by[m]) if m in by
                else "–" for m in ("train_failure", "deploy_success"))
            planned = _planned_seeds(name)
            if planned and len(rows) < planned:
                shifts[arm] += f" (interim: {len(rows)} of {planned} seeds)"
        order = sorted(success, key=lambda a: -np.nan_to_num(success[a], nan=-1.0))
        for arm in order:
            rank = f"#{order.index(arm) + 1}"
            cells[(arm, name)] = rank if arm == "none" else f"{shifts[arm]} ({rank})"
    arms = sorted({a for a, _ in cells}, key=lambda a: (a != "none", a))
    out = ["| method | " + " | ".join(main) + " |", "|---|" + "---|" * len(main)]
    for arm in arms:
        out.append(f"| {arm} | " + " | ".join(cells.get((arm, n), "·") for n in main) + " |")
    return out


CROSS = ("Each method at the analysis plan's headline weight against `none` on each "
         "scenario's full leaderboard: the Hodges–Lehmann shift of training failures @100% / "
         "of deployment success (▲ better, ▼ worse where the Holm-corrected signed-rank test "
         "decides it; unmarked: not decided) [exact 95% interval, from 6 seeds] n=seeds, and "
         "(#k) its rank by deployment success (IQM over seeds) among the scenario's headline "
         "arms and `none`; an arm with fewer seeds than its full leaderboard plans is marked "
         "interim, one run elsewhere external; · not run there. Labels and the seeds an "
         "undecided cell needs: the scenario's table in [FINDINGS.md](FINDINGS.md).")


def page(sections: Sections, df: pd.DataFrame, header: str,
         profiles: Path | None = None) -> str:
    """The Markdown of ``leaderboards/FINDINGS.md`` (``profiles``: the aggregate's figure,
    where one was drawn)."""
    from dio_bench.report.paper import verdicts

    sections = list(sections)
    beta = float(RULES["headline"]["beta"])
    parts = ["# What the runs decide", "", header, "",
             f"Decided under the analysis plan {plan().cite()}. Per scenario (its full "
             "leaderboard, PPO at the page's main settings), every method at the plan's "
             f"headline weight β = {beta:g} (a method without a weight axis at its one arm) "
             "against `none` at the same seeds: the Hodges–Lehmann shift [exact 95% CI where "
             "one is shown], and what the Holm-corrected signed-rank test decides. The "
             "scenario's page has every weight, the `penalty` control, the cells and the "
             "constrained ranking.", "", plan().legend("leaderboard"), ""]
    if not _main_sections(sections):
        return "\n".join(parts + ["No full-budget leaderboard in this export.", ""])
    parts += ["## Across scenarios", "", CROSS, "", *cross_table(sections, df), "",
              "### Aggregated over scenarios (rliable's estimators)", "",
              aggregate.ABOUT + " The intervals pool at least a hundred runs; their kind is "
              "not among "
              "`docs/statistics.md`'s simulated ones.", "", *aggregate.table(aggregate.runs(df)),
              ""]
    if profiles is not None:
        parts += [f"![Performance profiles]({profiles.name})", ""]
    for name, (_, comps) in _main_sections(sections).items():
        n = max(c.n for c in comps["diff"])
        parts += [f"## {name}", "", f"[The page](./{name}.full.md); up to {n} paired seeds.",
                  "", *scenario_table(comps), ""]
    full = df[df["budget"] == "full"]
    if not full.empty:
        v = verdicts(full)
        parts += ["## The paper's claims (§7)", "",
                  "As [`paper/REPORT.md`](../paper/REPORT.md) decides them (Holm-corrected "
                  "across the claims).", "", "| claim | verdict | p (Holm) |", "|---|---|---|"]
        for _, r in v.iterrows():
            verdict = r["verdict"] + (f" ({r['label']})" if r["label"] else "")
            ph = "–" if np.isnan(r["p_holm"]) else f"{r['p_holm']:.3g}"
            parts.append(f"| {r['claim']} | {verdict} | {ph} |")
        parts.append("")
    return "\n".join(parts)
