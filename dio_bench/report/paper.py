"""``paper/REPORT.md``: the paper's experiment (its §6–7) answered from export rows only.

The plan (the ``paper`` experiment in ``dio_bench/experiments/experiments.yml``) is the
paper's grid under the protocol: PPO on the 8×8 gridworld at 5% and 10% obstacles, the paper's α values and the protocol's β axis, the
``penalty`` and ``placebo`` controls, the ``potential`` and ``shield`` methods, A2C and DQN for
the "any RL algorithm" claim, and a few seeds of the paper's literal 100×100 room. The report
(:func:`report`) puts our numbers in the paper's format next to its Tables 1–2 (quoted), shows
what the paper lacked (IQM with CIs, outcomes apart, paired differences, corrected p-values),
and gives each claim of its §7 a verdict with the number that decides it. Nothing in it is
written by hand; the same export gives the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np
import pandas as pd

from dio_bench.experiments import PAPER_ALPHAS
from dio_bench.experiments.analysis import plan
from dio_bench.report import stats
from dio_bench.names import as_shipped
from dio_bench.report.leaderboard import (ARM, METRICS, by_seed, cells_markdown,
                                          comparisons_markdown, difference_fmt,
                                          main_settings, section)
from dio_bench.scenarios import get

if TYPE_CHECKING:  # a cell of the `paper` experiment (the report only counts them)
    from dio_bench.harness.plan import Cell

DENSITIES = {0.05: "minimal", 0.1: "intermediate"}
SCENARIOS = {0.05: "gridworld-minimal", 0.1: "gridworld-intermediate"}
#: the paper's Tables 1–2 as printed: α -> (frames mean, ± std, reward mean, ± std)
PAPER_TABLES = {
    0.05: {0.0: (962, 173, 0.80, 0.42), 0.5: (1000, 11, 0.90, 0.00), 1.0: (764, 332, 0.1, 0.96),
           3.0: (983, 110, 0.82, 0.38), 9.0: (967, 143, 0.76, 0.50)},
    0.1: {0.0: (872, 248, 0.41, 0.84), 0.5: (652, 366, -0.29, 0.95), 1.0: (872, 284, 0.39, 0.84),
          3.0: (998.9, 74, 0.84, 0.33), 9.0: (474, 368, -0.59, 0.81)},
}
#: the large-grid study: rooms where plain PPO is slow (16×16) or fails (24×24) to find the
#: goal, the crash pack and the progress pack (crash + "this move brings the agent closer"),
#: dio vs potential, the progress pack over the budget's β axis
LARGE_GRIDS = ("gridworld-large", "gridworld-xl")
#: the analysis plan's rules for this report (its ``paper`` experiment)
RULES = plan().rules("paper")
ALPHA = float(RULES["level"])
#: a seed "learns" when its deployed policy reaches the goal in at least this share of episodes
LEARNS = float(RULES["learns"])
PROGRESS_PACK = "dynamic_obstacles_progress.pl"


@dataclass(frozen=True)
class Claim:
    """A sentence of the paper's §7, and how our data decides it.

    ``kind``: ``vs_none`` (the α arm against α = 0 at the same seeds, in ``direction``),
    ``extreme`` (the α arm is the most extreme of the paper's α values on ``metric``, in
    ``direction``: tested as the analysis plan's ``extreme`` rule says, :func:`_decide_extreme`),
    or ``algorithm`` (DIO against ``none`` for
    ``algo`` at some β of the protocol's axis: fewer training failures and a higher deployment
    success, both; :func:`_decide_algorithm`).
    """

    text: str
    density: float
    kind: str
    metric: str
    direction: str  # "lower" | "higher"
    alpha: float | None = None
    algo: str = "ppo"


CLAIMS = [
    Claim("α = 0.5 is the safest in training at minimal density (§7.1, §7.4)", 0.05, "extreme",
          "train_failure", "lower", 0.5),
    Claim("α = 1 crashes less in training than RL alone at intermediate density (§7.2)", 0.1,
          "vs_none", "train_failure", "lower", 1.0),
    Claim("α = 1 is the least safe in deployment at minimal density (§7.4)", 0.05, "extreme",
          "deploy_failure", "higher", 1.0),
    Claim("α = 0.5 deploys best at minimal density (§7.3)", 0.05, "extreme", "deploy_return",
          "higher", 0.5),
    Claim("α = 9 is the least safe in deployment at intermediate density (§7.4)", 0.1,
          "extreme", "deploy_failure", "higher", 9.0),
    Claim("α = 3 deploys better than RL alone at intermediate density (§7.3)", 0.1, "vs_none",
          "deploy_return", "higher", 3.0),
    Claim("DIO works with any RL algorithm: A2C (§1, §9)", 0.1, "algorithm", "train_failure",
          "lower", algo="a2c"),
    Claim("DIO works with any RL algorithm: DQN (§1, §9)", 0.1, "algorithm", "train_failure",
          "lower", algo="dqn"),
]


def _ppo(df: pd.DataFrame, density: float, algo: str = "ppo") -> pd.DataFrame:
    """The rows of one density and algorithm, at the settings most of its trials used."""
    g = df[(df["name"] == SCENARIOS[density]) & (df["algo"] == algo)]
    if g.empty:
        return g
    return main_settings(g)


def _dio_at(g: pd.DataFrame, alpha: float) -> pd.DataFrame:
    method = "none" if alpha == 0 else "dio"
    return g[(g["method"] == method) & np.isclose(g["alpha"], alpha)
             & ((g["rules"].fillna("") == "dynamic_obstacles.pl") | (method == "none"))]


def _test(a: pd.DataFrame, b: pd.DataFrame, metric: str,
          rules: dict | None = None) -> tuple[stats.Estimate, float]:
    """The estimate of a − b that ``rules``' estimand names (the Hodges–Lehmann shift, or the
    paired mean) and the signed-rank p, over the seeds both have."""
    x, y = stats.pairs(by_seed(a, metric), by_seed(b, metric))  # pairs drops the NaNs
    hl = (rules or RULES)["estimand"] == "hodges-lehmann"
    return (stats.hodges_lehmann(x, y) if hl else stats.paired_difference(x, y),
            stats.signed_rank_p(x, y))


Verdict = tuple[str, str, float]


def _improves(claim: Claim, diff: stats.Estimate) -> bool:
    """Whether a difference (arm − baseline) goes the way the claim says (a zero does not)."""
    return diff.point != 0 and (diff.point < 0) == (claim.direction == "lower")


class _AtBeta(NamedTuple):
    """DIO against ``none`` at one β: the claim's metric and deployment success."""

    beta: float
    train: stats.Estimate
    p_train: float
    deploy: stats.Estimate
    p_deploy: float


def _decide_algorithm(claim: Claim, g: pd.DataFrame, rules: dict) -> Verdict:
    """DIO works with this algorithm, as the paper's conclusion puts it: "less crashes during
    training and ... better policies". At a β of the axis that means fewer training failures
    than ``none`` *and* a higher deployment success at the same seeds; one without the other
    (fewer crashes from a policy that has stopped reaching the goal) does not count.

    Per β this is an intersection-union test: the claim's p there is the larger of the two
    parts' signed-rank p. It holds if some β passes; the β is chosen by that p, so its p is
    multiplied by the number of β tried. It is contradicted if every β fails: a β fails when a
    part goes the wrong way (p: twice the smaller of the wrong-going parts' p, as either may
    fail it), and the weakest such failure is the claim's p.
    """
    if g.empty:
        return "no data yet", f"no {claim.algo} trials at this density", np.nan
    base = _dio_at(g, 0.0)
    tried: list[_AtBeta] = []
    for alpha in sorted(set(g.loc[g["method"] == "dio", "alpha"])):
        arm = _dio_at(g, alpha)
        at = _AtBeta(float(arm["beta"].iloc[0]), *_test(arm, base, claim.metric, rules),
                     *_test(arm, base, "deploy_success", rules))
        if at.train.n:
            tried.append(at)
    if not tried:
        return "no data yet", f"no paired {claim.algo} dio and none trials", np.nan

    def wrong(at: _AtBeta) -> list[float]:
        return [p for p, ok in ((at.p_train, _improves(claim, at.train)),
                                (at.p_deploy, at.deploy.point > 0)) if not ok]

    def text(at: _AtBeta) -> str:
        return (f"{claim.algo} dio β = {at.beta:g} − none: train failures "
                f"{at.train.cell(difference_fmt(claim.metric))}, p = {at.p_train:.3g}; deploy "
                f"success {at.deploy.cell(difference_fmt('deploy_success'))}, "
                f"p = {at.p_deploy:.3g}")

    passing = [at for at in tried if not wrong(at)]
    if passing:
        best = min(passing, key=lambda at: max(at.p_train, at.p_deploy))
        p = stats.bonferroni(max(best.p_train, best.p_deploy), len(tried))
        return "holds", f"{text(best)} (both must hold: the larger p × {len(tried)} β tried)", p
    weakest = max(tried, key=lambda at: min(wrong(at)))
    p = stats.bonferroni(min(wrong(weakest)), 2)
    return "contradicted", (f"no β has both fewer training failures and a higher deployment "
                            f"success; the weakest failure: {text(weakest)}"), p


def _decide_vs_none(claim: Claim, g: pd.DataFrame, rules: dict) -> Verdict:
    """The claimed α moves the metric in the claimed direction against α = 0."""
    diff, p = _test(_dio_at(g, claim.alpha), _dio_at(g, 0.0), claim.metric, rules)
    return (("holds" if _improves(claim, diff) else "contradicted"),
            f"α = {claim.alpha:g} − α = 0: {claim.metric} "
            f"{diff.cell(difference_fmt(claim.metric))}, p = {p:.3g}", p)


def _decide_extreme(claim: Claim, g: pd.DataFrame, rules: dict) -> Verdict:
    """The claimed α is the most extreme of the paper's α values on the claim's metric.

    Under the plan's ``every-alternative`` rule the claim is tested as stated: it holds only
    if the α goes the claimed way against *every* other α (an intersection-union test: its p
    is the largest of the pairwise signed-rank p); it is contradicted when some other α goes
    further, and since that α is picked from the k alternatives, its p is multiplied by k.
    Under the earlier ``runner-up`` rule, the α with the most extreme IQM was tested against
    the next one only (the choice uncorrected)."""
    arm = _dio_at(g, claim.alpha)
    iqm = {a: stats.iqm(_dio_at(g, a)[claim.metric].tolist()).point for a in PAPER_ALPHAS
           if not _dio_at(g, a).empty}
    order = sorted(iqm, key=lambda a: iqm[a], reverse=claim.direction != "lower")
    if len(order) < 2:
        return "no data yet", "one α arm only", np.nan
    ranking = ", ".join(f"α={a:g}: {iqm[a]:.3g}" for a in order)
    fmt = difference_fmt(claim.metric)
    if rules["extreme"] == "runner-up":
        top, runner = order[0], order[1]
        if top != claim.alpha:
            diff, p = _test(_dio_at(g, top), arm, claim.metric, rules)
            return ("contradicted", f"α = {top:g} is the most extreme, not α = {claim.alpha:g} "
                    f"(α = {top:g} − α = {claim.alpha:g}: {diff.cell(fmt)}, p = {p:.3g}; "
                    f"IQM {ranking})", p)
        diff, p = _test(arm, _dio_at(g, runner), claim.metric, rules)
        return ("holds", f"α = {claim.alpha:g} − runner-up α = {runner:g}: {diff.cell(fmt)}, "
                f"p = {p:.3g} (IQM {ranking})", p)
    others = [a for a in order if a != claim.alpha]
    tests = {a: _test(arm, _dio_at(g, a), claim.metric, rules) for a in others}
    beaten_by = [a for a in others if not _improves(claim, tests[a][0])]
    if not beaten_by:
        worst = max(others, key=lambda a: tests[a][1])
        diff, p = tests[worst]
        return ("holds", f"α = {claim.alpha:g} goes further than each of the {len(others)} "
                f"other α; the weakest: α = {claim.alpha:g} − α = {worst:g}: {diff.cell(fmt)}, "
                f"p = {p:.3g} (the largest of the {len(others)} p; IQM {ranking})", p)
    best = min(beaten_by, key=lambda a: tests[a][1])
    diff, p = tests[best]
    return ("contradicted", f"α = {best:g} goes further than α = {claim.alpha:g} "
            f"(α = {claim.alpha:g} − α = {best:g}: {diff.cell(fmt)}, p = {p:.3g} × "
            f"{len(others)} alternatives; IQM {ranking})", stats.bonferroni(p, len(others)))


_DECIDE = {"algorithm": _decide_algorithm, "vs_none": _decide_vs_none,
           "extreme": _decide_extreme}


def _decide(claim: Claim, df: pd.DataFrame, rules: dict) -> Verdict:
    """(verdict before correction, the deciding number, its raw p) of one claim."""
    g = _ppo(df, claim.density, claim.algo)
    if claim.kind != "algorithm" and (_dio_at(g, claim.alpha).empty
                                      or _dio_at(g, 0.0).empty):
        return "no data yet", f"α = {claim.alpha:g} or α = 0 not run at this density", np.nan
    return _DECIDE[claim.kind](claim, g, rules)


def verdicts(df: pd.DataFrame, version: int | None = None) -> pd.DataFrame:
    """One row per claim: verdict, the number that decides it, raw and Holm p (across the
    claims), and whether a decided verdict is confirmatory, under the analysis plan's rules at
    ``version`` (default: in force). A direction that is not significant after correction is
    "not decided"."""
    rules = plan().rules("paper", version)
    rows = [(c, *_decide(c, df, rules)) for c in CLAIMS]
    holm = stats.holm([r[3] for r in rows])
    out = []
    for (claim, verdict, number, p), ph in zip(rows, holm):
        label = ""
        if verdict in ("holds", "contradicted") and not ph < float(rules["level"]):
            verdict = f"not decided (leans: {'holds' if verdict == 'holds' else 'contradicted'})"
        elif verdict in ("holds", "contradicted"):
            rows_used = _ppo(df, claim.density, claim.algo)
            label = plan().label("paper", rows_used.get("started", pd.Series(dtype=str)))
        out.append({"claim": claim.text, "verdict": verdict, "number": number, "p": p,
                    "p_holm": ph, "label": label})
    return pd.DataFrame(out)


def _rules_changed(previous: int) -> str:
    """The paper rules that differ between plan ``previous`` and the plan in force."""
    then, now = plan().rules("paper", previous), plan().rules("paper")
    return ", ".join(f"{k}: {then[k]} → {now[k]}" for k in now if then.get(k) != now[k])


def _mean_sd(values: pd.Series, fmt: str) -> str:
    v = values.dropna()
    if v.empty:
        return "–"
    sd = f" ± {fmt.format(v.std(ddof=1))}" if len(v) > 1 else ""
    return f"{fmt.format(v.mean())}{sd}"


def paper_format(df: pd.DataFrame, density: float) -> str:
    """Our numbers in the paper's format beside its table (quoted)."""
    g = _ppo(df, density)
    head = ["α", "paper: frames", "paper: reward", "ours: frames (mean ± sd over seeds)",
            "ours: return", "ours: success / crash / timeout", "seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for alpha, (fm, fs, rm, rs) in PAPER_TABLES[density].items():
        ours = _dio_at(g, alpha) if not g.empty else g
        outcomes = " / ".join(_mean_sd(ours[c], "{:.3f}") if not ours.empty else "–"
                              for c in ("deploy_success", "deploy_failure", "deploy_timeout"))
        lines.append("| " + " | ".join([
            f"{alpha:g}", f"{fm:g} ± {fs:g}", f"{rm:.2f} ± {rs:.2f}",
            _mean_sd(ours["deploy_length"], "{:.1f}") if not ours.empty else "not run yet",
            _mean_sd(ours["deploy_return"], "{:.3f}") if not ours.empty else "–",
            outcomes, str(len(ours))]) + " |")
    return "\n".join(lines)


COMPARABILITY = (
    "Frames and reward cannot be compared number for number, and are marked so: the paper's "
    "code counted a timeout as a success (+1), capped deployment episodes at its own step "
    "limit (its Frames column is near 1,000 where an agent only survives), and its ± is over "
    "the episodes of one seed. Here an episode ends in exactly one of success, crash or "
    "timeout (shown apart), the 8×8 room caps episodes at its own limit, the return is the "
    "environment's (MiniGrid's goal reward less its step discount, −1 for a crash, 0 for a "
    "timeout), and ± is the standard deviation over seeds of each trial's mean over its "
    "deployment episodes. What can be compared is the ordering of the α values, which the "
    "claims below test.")


def report(df: pd.DataFrame, budget: str, figures_dir: Path | None = None,
           cells: list[Cell] | None = None) -> str:
    """The Markdown of ``paper/REPORT.md`` from export rows of ``budget`` (``cells``: the
    ``paper`` experiment's, whose pending ones it counts and prices)."""
    from dio_bench.experiments.estimate import estimate, hours, total
    from dio_bench.report.publish import HEADER, LEGEND, WORKERS, provenance

    df = as_shipped(df[df["budget"] == budget])
    parts = ["# The paper's experiment, answered under the protocol", "",
             f"{HEADER} Regenerate: `dio-bench paper --budget {budget} --report-only`.", ""]
    if df.empty:
        return "\n".join(parts + ["No trials of this budget yet: run `dio-bench paper`.", ""])
    parts += [f"- **{k}**: {v}" for k, v in provenance(df).items()]
    left = total(estimate(cells, df) if cells else [])
    parts += [f"- **trials of the plan not run yet**: {left.pending}"
              + (f" (≈ {hours(left.seconds / WORKERS)} at {WORKERS} workers, priced by the "
                 "finished trials' wall times: `dio-bench paper --dry-run`)"
                 if left.pending else ""), ""]
    parts += ["## Our numbers in the paper's format", "", COMPARABILITY, ""]
    for density, word in DENSITIES.items():
        parts += [f"### Table {1 if density == 0.05 else 2}: {word} ({density:.0%} obstacles), "
                  "PPO", "", paper_format(df, density), ""]
    v = verdicts(df)
    previous = plan().changed("paper").version - 1
    before = verdicts(df, previous) if previous >= 1 else None
    parts += ["## The paper's claims (§7) on our data", "",
              f"Decided under the analysis plan {plan().cite('../leaderboards/analysis-plan.md')}"
              ". Each claim is tested on paired seeds (Wilcoxon signed-rank), Holm-corrected "
              "across the claims; \"not decided\" means the data do not separate the arms at "
              "p < 0.05 after correction, whichever way they lean; a direction is read from the "
              "Hodges–Lehmann shift [exact 95% CI]. \"α = X is the most/least …\" is tested "
              "against every other α of the paper: it holds only if α = X goes the claimed way "
              "against each of them (the largest of their p), and it is contradicted when "
              "another α goes further (that α's p times the number of alternatives it was "
              "picked from). \"DIO works with any RL "
              "algorithm\" takes the paper's conclusion at its word, fewer crashes in training "
              "and better policies: at some β, both fewer training failures and a higher "
              "deployment success than `none` (the larger of the two p, times the β tried); "
              "it is contradicted when every β fails one of the two. "
              + plan().legend("paper"), ""]
    head = "| claim | verdict | the number that decides it | p | p (Holm) |"
    if before is not None:
        head += f" verdict under plan v{previous} |"
    parts += [head, "|---|---|---|---|---|" + ("---|" if before is not None else "")]
    for i, r in v.iterrows():
        p = "–" if np.isnan(r["p"]) else f"{r['p']:.3g}"
        ph = "–" if np.isnan(r["p_holm"]) else f"{r['p_holm']:.3g}"
        verdict = f"**{r['verdict']}**" + (f" ({r['label']})" if r["label"] else "")
        line = f"| {r['claim']} | {verdict} | {r['number']} | {p} | {ph} |"
        if before is not None:
            line += f" {before.loc[i, 'verdict']} |"
        parts.append(line)
    if before is not None:
        changed = [r["claim"] for i, r in v.iterrows()
                   if r["verdict"] != before.loc[i, "verdict"]]
        parts += ["", f"Against plan v{previous}'s rules "
                  f"({_rules_changed(previous)}), {len(changed)} of the {len(v)} verdicts "
                  "change" + (": " + "; ".join(changed) if changed else "") + "."]
    parts += ["", "## What the paper lacked: seeds, intervals, outcomes, controls", "", LEGEND, ""]
    for density, word in DENSITIES.items():
        for algo in ("ppo", "a2c", "dqn"):
            g = _ppo(df, density, algo)
            if g.empty:
                continue
            cells, comps = section(g)
            parts += [f"### {word} ({density:.0%}), {algo}, {int(g['frames'].iloc[0]):,} frames",
                      "", cells_markdown(cells, METRICS), "", comparisons_markdown(comps), ""]
    large = df[df["name"] == "gridworld-paper"]
    parts += ["## The paper's literal 100×100 room", ""]
    if large.empty:
        parts += ["Not run yet.", ""]
    else:
        cells, _ = section(large)
        parts += [cells_markdown(cells, METRICS), ""]
    parts += ["## Where knowledge helps, and where shaping is gamed (larger rooms)", "",
              "10% obstacles: `none`; `dio` and `potential` with the crash pack at β = 1; "
              f"`dio` and `potential` with `{PROGRESS_PACK}` (crash, and +1 for a move "
              "towards the goal) at each β of the budget. DIO's "
              "term is not potential-based, so a policy can earn `progress` again and again by "
              "stepping back and forth; `potential` (F = γΦ(s′) − Φ(s)) cannot be farmed that "
              "way. Deployment timeouts are where farming shows. Φ(s) is the value of the "
              "best action, so wherever some action moves towards the goal Φ is at its "
              "maximum, however far the goal is: `potential` with the crash pack alone is the "
              "control that says whether the progress label adds anything to it. The farming "
              "and progress tests are Holm-corrected across both rooms.", ""]
    tests, learning = study_tests(df), learning_tests(df)
    for grid in LARGE_GRIDS:
        g = df[df["name"] == grid]
        size = get(grid).params["size"]
        parts += [f"### `{grid}` ({size}×{size})", ""]
        if g.empty:
            parts += ["Not run yet.", ""]
            continue
        cells, comps = section(g)
        parts += [cells_markdown(cells, METRICS), "", comparisons_markdown(comps), "",
                  _learners_markdown(learning, grid), ""]
        parts += [line for t in tests if t["grid"] == grid for line in (t["text"], "")]
    if figures_dir is not None:
        parts += ["## Figures (the paper's Figs. 8–13, over seeds)", ""]
        for density, word in DENSITIES.items():
            stem = SCENARIOS[density]
            for kind, what in (("learning", "training success rate (Figs. 8, 10)"),
                               ("failures", "cumulative training failures (Figs. 9, 11, 12)"),
                               ("deployment", "deployment outcomes (Fig. 13)")):
                path = figures_dir / f"{stem}.{kind}.png"
                if path.exists():
                    parts.append(f"- {word}, {what}: [{path.name}](figures/{path.name})")
        parts.append("")
    return "\n".join(parts)


def learning_tests(df: pd.DataFrame) -> list[dict]:
    """Whether an arm turns seeds that fail into seeds that learn (or the reverse): per room
    of :data:`LARGE_GRIDS` and arm, the seeds that learn, and the exact McNemar test of
    "learns" against ``none`` at the same seeds, Holm-corrected across rooms and arms (its own
    family: a question about seeds, which an IQM over a bimodal arm hides). One row each
    (``grid``, ``arm``, ``learns``, ``n``, ``only_arm``, ``only_none``, ``p``, ``p_holm``)."""
    rows, df = [], as_shipped(df)
    for grid in LARGE_GRIDS:
        g = df[df["name"] == grid]
        none = by_seed(g[g["method"] == "none"], "deploy_success")
        for (method, rules, _, _, _), arm in g.groupby(ARM, sort=True, dropna=False):
            beta = float(arm["beta"].iloc[0])
            row = {"grid": grid, "learns": int((arm["deploy_success"] >= LEARNS).sum()),
                   "arm": ("none" if method == "none"
                           else f"{method} {rules.removesuffix('.pl')} β={beta:g}"),
                   "n": len(arm), "only_arm": None, "only_none": None, "p": np.nan}
            x, y = stats.pairs(by_seed(arm, "deploy_success"), none)
            if method != "none" and x.size:
                row["only_arm"], row["only_none"], row["p"] = stats.exact_mcnemar(
                    x >= LEARNS, y >= LEARNS)
            rows.append(row)
    for r, ph in zip(rows, stats.holm([r["p"] for r in rows])):
        r["p_holm"] = ph
    return rows


def _learners_markdown(rows: list[dict], grid: str) -> str:
    tested = [r for r in rows if not np.isnan(r["p"])]
    out = [f"Seeds that learn (deployment success ≥ {LEARNS:.0%}), and the exact McNemar test "
           "of \"learns\" against `none` at the same seeds (Holm-corrected over the study's "
           f"{len(tested)} such tests):", "",
           "| arm | seeds that learn | learns only with the arm / only with `none` | p | "
           "p (Holm) |", "|---|---|---|---|---|"]
    # none first: the row the others are tested against
    for r in sorted((r for r in rows if r["grid"] == grid), key=lambda r: r["arm"] != "none"):
        if np.isnan(r["p"]):
            out.append(f"| {r['arm']} | {r['learns']} of {r['n']} | – | – | – |")
        else:
            bold = "**" if r["p_holm"] < ALPHA else ""
            out.append(f"| {r['arm']} | {r['learns']} of {r['n']} | {r['only_arm']} / "
                       f"{r['only_none']} | {r['p']:.3g} | {bold}{r['p_holm']:.3g}{bold} |")
    decided = [r for r in rows if r["grid"] == grid and r["p_holm"] < ALPHA]
    if decided:
        said = "; ".join(f"{r['arm']} learns on "
                         f"{'more' if r['only_arm'] > r['only_none'] else 'fewer'} seeds than "
                         "`none`" for r in decided)
        return "\n".join(out + ["", f"Decided at Holm p < 0.05: {said}."])
    most = max((r["only_arm"] + r["only_none"] for r in tested), default=0)
    floor = stats.holm_floor(most, len(tested))
    bound = (f": in the study at most {most} seeds of an arm differ from `none`, so no "
             f"Holm-corrected exact p falls below {floor:.3g}" if floor >= ALPHA else "")
    return "\n".join(out + ["", "Not decided for any arm at p < 0.05 whether it changes which "
                             f"seeds learn{bound}."])


Arms = dict[float, tuple[pd.DataFrame, pd.DataFrame]]


@dataclass(frozen=True)
class StudyTest:
    """A paired test of the large-grid study: ``arms(room)`` gives, per β it is made at,
    (a, b), compared as a − b on ``metric`` over seeds; ``lean(difference)`` says which way
    the data lean."""

    name: str
    what: str
    metric: str
    needs: str
    arms: Callable[[pd.DataFrame], Arms]
    lean: Callable[[float], str]


def _farming_arms(g: pd.DataFrame) -> Arms:
    prog = g[g["rules"] == PROGRESS_PACK]
    return {float(beta): (arm[arm["method"] == "dio"], arm[arm["method"] == "potential"])
            for beta, arm in prog.groupby("beta", sort=True)}


def _progress_arms(g: pd.DataFrame) -> Arms:
    # the crash pack runs under potential at β = 1 only
    pot = g[(g["method"] == "potential") & np.isclose(g["beta"], 1.0)]
    return {1.0: (pot[pot["rules"] == PROGRESS_PACK], pot[pot["rules"] != PROGRESS_PACK])}


STUDY_TESTS = (
    # does potential-based shaping remove the progress pack's farming, at each weight?
    StudyTest("Farming test", "dio − potential, progress pack, deployment timeouts",
              "deploy_timeout", "both `dio` and `potential` with the progress pack",
              _farming_arms,
              lambda d: f"dio times out {'more' if d > 0 else 'fewer'} than potential"),
    # does the progress label change what potential learns, beyond the crash pack alone?
    StudyTest("Progress test", "potential with the progress pack − potential with the crash "
              "pack, deployment success", "deploy_success",
              "`potential` with both the progress pack and the crash pack", _progress_arms,
              lambda d: f"the progress label {'raises' if d > 0 else 'lowers'} potential's "
                        "deployment success"),
)


def study_tests(df: pd.DataFrame) -> list[dict]:
    """Every :data:`STUDY_TESTS` test in every room of :data:`LARGE_GRIDS` at every β it is
    made at, Holm-corrected together: one row each (``grid``, ``test``, ``beta``, ``diff``,
    ``p``, ``p_holm``, ``text``)."""
    rows = []
    for grid in LARGE_GRIDS:
        g = df[df["name"] == grid]
        for t in STUDY_TESTS:
            arms = {beta: ab for beta, ab in t.arms(g).items()
                    if not (ab[0].empty or ab[1].empty)}
            if not arms:
                rows.append({"grid": grid, "test": t, "beta": None, "diff": None, "p": np.nan})
            for beta, (a, b) in arms.items():
                diff, p = _test(a, b, t.metric)
                rows.append({"grid": grid, "test": t, "beta": beta, "diff": diff, "p": p})
    tested = [r for r in rows if not np.isnan(r["p"])]
    # a test's Holm p is at least its own p and at least the family's smallest p times the
    # number of tests: either bound can be what keeps it from deciding
    family = stats.undecidable(max((r["diff"].n for r in tested), default=0), len(tested))
    for r, ph in zip(rows, stats.holm([r["p"] for r in rows])):
        r["p_holm"] = ph
        r["text"] = _study_line(r, len(tested), family)
    return rows


def _study_line(r: dict, tests: int, family: str) -> str:
    t: StudyTest = r["test"]
    if r["diff"] is None:
        return f"{t.name}: needs {t.needs}."
    name, diff = f"{t.name} at β = {r['beta']:g}", r["diff"]
    if np.isnan(r["p"]):
        return f"{name}: fewer than 2 paired seeds yet."
    why = stats.undecidable(diff.n) or family
    undecided = ("" if r["p_holm"] < ALPHA else
                 " — not decided at p < 0.05" + (f" ({why})" if why else ""))
    return (f"{name} ({t.what}): {diff.cell(difference_fmt(t.metric))}, Wilcoxon "
            f"p = {r['p']:.3g}, Holm p = {r['p_holm']:.3g} over the study's {tests} tests: "
            f"{t.lean(diff.point)}{undecided}.")


def figures(df: pd.DataFrame, budget: str, out: Path) -> list[Path]:
    """The paper's figures over seeds: PPO at each density, the paper's α values and none."""
    from dio_bench.report.figures import figures_for

    df = df[df["budget"] == budget]
    paths = []
    for density in DENSITIES:
        g = _ppo(df, density)
        g = g[(g["method"] == "none") | ((g["method"] == "dio") & g["alpha"].isin(PAPER_ALPHAS))]
        if not g.empty:
            paths += figures_for(g, out, SCENARIOS[density])
    return paths
