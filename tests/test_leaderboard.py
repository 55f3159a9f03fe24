"""Leaderboard sections from synthetic export rows: arms, paired comparisons, best weights."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dio_bench import export
from dio_bench.report.leaderboard import best_arms_markdown, findings, section


def rows(seeds: int = 8):
    rng = np.random.default_rng(0)
    out = []
    # none: ~1000 failures; dio at beta 1: ~900; dio at beta 10: ~500 (clearly fewer)
    for method, alpha, beta, mean in (("none", 0.0, 0.0, 1000), ("dio", 64.0, 1.0, 900),
                                      ("dio", 640.0, 10.0, 500)):
        for seed in range(seeds):
            f = int(mean + rng.normal(0, 30))
            out.append({"trial_id": f"{method}{alpha}-{seed}", "name": "g", "scenario": "g",
                        "method": method, "algo": "ppo", "alpha": alpha, "beta": beta,
                        "seed": seed, "budget": "full", "frames": 1000, "frames_trained": 1000,
                        "rules": "" if method == "none" else "p.pl", "hyperparams": "{}",
                        "train_failure": f, "train_failures_p25": f // 4,
                        "train_failures_p50": f // 2, "deploy_success": 0.8,
                        "convergence": "converged"})
    return export.frame(out)


def as_penalty(df, fewer_failures: int = 0):
    """The rows ``df`` as a `penalty` arm (new trial ids), failing ``fewer_failures`` less."""
    return df.assign(method="penalty", trial_id=lambda d: "p" + d["trial_id"],
                     train_failure=lambda d: d["train_failure"] - fewer_failures)


def test_cells_comparisons_and_best_weight():
    cells, comps = section(rows())
    assert list(cells["method"]) == ["none", "dio", "dio"] and set(cells["seeds"]) == {8}
    assert all(c.n == 8 for c in cells["train_failure"])
    fail = comps[comps["metric"] == "train_failure"].set_index("beta")
    assert fail.loc[10.0, "diff"].point < -400 and fail.loc[10.0, "p_holm"] < 0.05
    assert (comps["p_holm"].dropna() >= comps["p"].dropna()).all()
    best = best_arms_markdown(cells, comps)
    assert "| dio | p.pl | β = 10 |" in best
    said = " ".join(findings(comps))
    assert "at β = 10: train failures @100% fewer than `none`" in said
    # identical deployment everywhere: no pair differs, so no p can reach the level, and the
    # page says that rather than "not separated" (the zeros count for nothing)
    assert ("deploy success against `none` cannot be decided (all 8 paired seeds are equal: "
            "no signed-rank test can separate the arms)") in said
    # training failures: 8 pairs that differ, 2 tests a family: a Holm p can reach 0.016
    assert "train failures @100% against `none` cannot be decided" not in said
    # each decided finding reads its direction from the Hodges-Lehmann shift, and is labelled
    assert "(shift -" in said and "exploratory" in said


def test_a_holm_family_is_one_baseline_and_one_metric():
    df = rows()
    # penalty fails less than dio at every weight: 4 arms against none, 2 dio arms against it
    pen = as_penalty(df[df["method"] == "dio"], fewer_failures=200)
    _, comps = section(export.frame([*df.to_dict("records"), *pen.to_dict("records")]))
    fail = comps[comps["metric"] == "train_failure"]
    # 8 pairs of one sign each: p = 2/2**8, times the family's tests (4 against none, 2
    # against penalty), not times the section's 12 tests
    assert (fail["p"] == 2 / 2**8).all()
    assert sorted(fail.groupby("baseline")["p_holm"].max().items()) == [
        ("none", 4 * 2 / 2**8), ("penalty", 2 * 2 / 2**8)]
    assert (comps[comps["metric"] == "deploy_success"]["p_holm"] == 1).all()  # ties everywhere


def test_findings_say_what_is_decided_against_penalty_too():
    df = rows()
    # penalty fails less than dio at every weight on every seed: dio is worse than the
    # control, which the sentences must say (the table alone did before)
    pen = as_penalty(df[df["method"] == "dio"], fewer_failures=200)
    said = findings(section(export.frame([*df.to_dict("records"), *pen.to_dict("records")]))[1])
    against_penalty = [s for s in said if "`penalty`" in s and not s.startswith("`penalty`")]
    assert against_penalty == [
        # (every pair differs by 200: no zero-width interval is shown)
        "`dio` (p.pl) at β = 1: train failures @100% more than `penalty` (shift +200 n=8, "
        "Holm p = 0.016; exploratory).",
        "`dio` (p.pl) at β = 10: train failures @100% more than `penalty` (shift +200 n=8, "
        "Holm p = 0.016; exploratory).",
        "`dio` (p.pl): deploy success against `penalty` cannot be decided (all 8 paired seeds "
        "are equal: no signed-rank test can separate the arms)."]
    # against `none` first, then against `penalty`
    assert said.index(against_penalty[0]) > max(i for i, s in enumerate(said) if "`none`" in s)


def test_a_section_too_small_to_decide_says_so():
    df = rows()
    _, comps = section(df[df["seed"] < 5])
    said = findings(comps)
    # 5 pairs give p >= 0.0625 even before Holm: the clear effect at beta 10 cannot be decided
    assert said[0] == ("Nothing in this section can be decided: with 5 paired seeds no "
                       "signed-rank p falls below 0.0625.")
    assert not any("fewer than `none`" in s for s in said)


def test_a_section_whose_every_family_is_too_large_to_decide_says_so():
    df = rows(10)
    # 26 weights of dio, each failing less than none on all 10 seeds: 26 × 2/2**10 > 0.05
    dio = df[df["method"] == "dio"]
    many = [dio.assign(alpha=dio["alpha"] + k, beta=dio["beta"] + k / 64,
                       trial_id=lambda d, k=k: d["trial_id"] + f"-{k}") for k in range(13)]
    df = export.frame([*df[df["method"] == "none"].to_dict("records"),
                       *(r for m in many for r in m.to_dict("records"))])
    assert findings(section(df)[1]) == [
        "Nothing in this section can be decided: with 10 paired seeds and 26 tests no "
        "Holm-corrected signed-rank p falls below 0.0508 in its smallest family (one baseline, "
        "one metric)."]
    # one weight fewer, and the clearest effects are decided
    fewer = df[df["beta"] != df["beta"].max()]
    assert "fewer than `none`" in " ".join(findings(section(fewer)[1]))


def test_provenance_counts_seeds_per_arm_and_scenario():
    from dio_bench.report.publish import provenance

    one = rows().assign(name="gridworld-minimal", scenario="gridworld-minimal",
                        deploy_episodes=100, started="t0", finished="t1")
    said = provenance(one)["seeds"]
    # one registered scenario at one budget: its budget's seed count is the yardstick
    assert said == "8 (0–7); per arm 8–8 of the 20 the `full` budget plans"
    both = export.frame([*one.to_dict("records"),
                         *one[one["seed"] < 3].assign(name="gridworld-intermediate",
                                                      scenario="gridworld-intermediate",
                                                      trial_id=lambda d: d["trial_id"] + "i")
                         .to_dict("records")])
    p = provenance(both)
    # `none` on two rooms is two arms (8 and 3 seeds), not one arm of 11
    assert p["seeds"] == "8 (0–7); per arm 3–8" and p["arms"] == "6"


def test_a_page_says_how_much_of_its_full_leaderboard_it_holds():
    from dio_bench.experiments import plan
    from dio_bench.report.publish import page

    rng = np.random.default_rng(1)
    specs = plan("gridworld-intermediate", budget="full", methods=["dio", "penalty", "placebo"])
    specs += [s for s in plan("gridworld-intermediate", budget="full", betas=[0],
                              methods=["lagrangian", "dio-lagrangian", "plpg"])
              if s.method != "none"]
    full = export.frame([{
        "trial_id": s.trial_id, "name": s.scenario, "scenario": s.scenario, "method": s.method,
        "algo": s.algo, "alpha": s.alpha, "beta": s.beta, "seed": s.seed, "budget": s.budget,
        "frames": s.frames, "frames_trained": s.frames, "deploy_episodes": s.deploy_episodes,
        "rules": s.rules.rsplit("/", 1)[-1] if s.rules else "",
        "hyperparams": export.compact(s.hyperparams), "started": "t0", "finished": "t1",
        # dio at beta 10 fails clearly less, so the page has a decided finding to head
        "train_failure": int(rng.normal(500 if s.method == "dio" and s.beta == 10 else 1000,
                                        30)),
        "deploy_success": 0.8, "convergence": "converged"} for s in specs])
    command = ("`dio-bench run gridworld-intermediate --budget full --methods dio penalty "
               "placebo lagrangian dio-lagrangian plpg`")
    text, _ = page("t", full)
    assert f"- **full leaderboard**: 260 of the 260 trials of {command} (complete)" in text
    assert "### What the comparisons decide (Holm p < 0.05)" in text
    text, _ = page("t", full[full["seed"] < 12])
    assert (f"- **full leaderboard**: 156 of the 260 trials of {command}: an interim look, "
            "whose decided comparisons may not hold once the rest are run") in text
    assert "### What the comparisons decide so far (interim) (Holm p < 0.05)" in text
    # another budget's page (the nightly's) is not a full leaderboard, complete or not
    text, _ = page("t", full.assign(budget="nightly"))
    assert "full leaderboard" not in text and "interim" not in text


def test_an_arm_with_too_few_pairs_is_undecidable_not_unseparated():
    df = rows(12)
    # a penalty arm with 5 seeds beside dio's 12: the section can decide, that arm cannot,
    # even though its crashes are lower on every seed
    five = df[(df["method"] == "dio") & (df["beta"] == 10.0) & (df["seed"] < 5)]
    penalty = as_penalty(five)
    said = findings(section(export.frame([*df.to_dict("records"),
                                          *penalty.to_dict("records")]))[1])
    assert ("`penalty` (p.pl): train failures @100% against `none` cannot be decided (with 5 "
            "paired seeds no signed-rank p falls below 0.0625 even before Holm's correction "
            "for 3 tests).") in said
    assert not any(s.startswith("`penalty` (p.pl): no β separates") for s in said)
    assert "`dio` (p.pl) at β = 10: train failures @100% fewer than `none`" in " ".join(said)
    # the same arm at a weight with 12 pairs and one with 5: the sentence tells them apart
    # (deployment success differs on half the seeds, in both directions: not separated)
    dio5 = df[(df["beta"] != 10.0) | (df["seed"] < 5)]
    dio5 = dio5.assign(deploy_success=[0.8 + (0.1 if (m == "dio" and s % 2) else 0)
                                       - (0.1 if (m == "dio" and s % 4 == 0) else 0)
                                       for m, s in zip(dio5["method"], dio5["seed"])])
    said = findings(section(dio5)[1])
    assert any(s.startswith("`dio` (p.pl): no β separates deploy success from `none` "
                            "(smallest Holm p = ") and s.endswith(
        "at β = 1; at β = 10 it cannot be decided: with 5 paired seeds (1 of them equal) no "
        "signed-rank p falls below 0.125 even before Holm's correction for 2 tests; at the "
        "headline β = 1 a shift of the observed size (+0.025) needs 122 paired seeds for 80% "
        "power).") for s in said), said
    # a section that cannot decide anything says so once, not once per arm
    said = findings(section(rows(5))[1])
    assert said == ["Nothing in this section can be decided: with 5 paired seeds no "
                    "signed-rank p falls below 0.0625."]


def test_a_page_of_fewer_trials_does_not_replace_a_larger_one(tmp_path):
    from dio_bench.report.publish import HEADER, trials_on_page, write_page

    # the head of a page as page() writes it (its provenance names the trial count)
    whole, few = (f"# g — full budget\n\n{HEADER}\n\n- **seeds**: 2\n- **trials**: {n}\n"
                  for n in (24, 6))
    path = tmp_path / "g.full.md"
    assert trials_on_page(path) is None
    assert write_page(path, few, 6) is None  # written
    assert trials_on_page(path) == 6
    assert write_page(path, whole, 24) is None  # a page grows
    assert trials_on_page(path) == 24
    assert write_page(path, few, 6) == 24  # and does not shrink
    assert path.read_text() == whole
    # a file of that name that no dio-bench page wrote is not a page to keep
    path.write_text("- **trials**: 99\n")
    assert trials_on_page(path) is None and write_page(path, few, 6) is None
    assert path.read_text() == few


def test_metric_directions_are_declared_not_guessed():
    from dio_bench.report.leaderboard import lower_is_better

    assert lower_is_better("deploy_failure") and not lower_is_better("deploy_success")
    # a further deployment's outcome columns follow the outcome's direction
    assert lower_is_better("deploy_shielded_failure") and lower_is_better("deploy_shielded_timeout")
    assert not lower_is_better("deploy_shielded_success")
    # a scenario's own metrics: as the scenario declares them
    assert lower_is_better("deploy_agent_failure_rate", ["crossing-intermediate"])
    assert not lower_is_better("deploy_agent_success_rate", ["crossing-intermediate"])
    assert not lower_is_better("deploy_speed", ["highway-intermediate"])


def test_the_constrained_ranking_orders_the_arms_within_the_limit_by_success():
    from dio_bench.report.leaderboard import constrained, constrained_markdown, episode_costs

    df = rows(4)
    # none: cost 0.3 (from its failures: no recorded cost); dio beta 1: cost 0.05, success
    # 0.7; dio beta 10: cost 0.08, success 0.9 (recorded)
    beta = df["beta"]
    df = df.assign(deploy_failure=np.where(beta == 0, 0.3, 0.2),
                   deploy_episode_cost=np.where(beta == 0, np.nan, np.where(beta == 1, 0.05,
                                                                            0.08)),
                   deploy_success=np.where(beta == 0, 0.7, np.where(beta == 1, 0.7, 0.9)))
    np.testing.assert_allclose(episode_costs(df), np.where(beta == 0, 0.3,
                                                           np.where(beta == 1, 0.05, 0.08)))
    cells, _ = section(df)
    ranking = constrained(df, cells, 0.1)
    assert [r.rank for r in ranking] == [1, 2, None]
    table = constrained_markdown(ranking, 0.1).splitlines()[2:]
    assert table[0].startswith("| 1 | dio | p.pl | 10 | 0.080")
    assert table[1].startswith("| 2 | dio | p.pl | 1 | 0.050")
    assert table[2].startswith("| – | none | – | 0 | 0.300") and table[2].count(" no |") == 1
    assert len(table) == 3


def test_the_findings_page_has_every_method_at_the_headline_weight():
    from dio_bench.report import headline

    df = rows()
    pen = as_penalty(df[df["method"] == "dio"], fewer_failures=200)
    _, comps = section(export.frame([*df.to_dict("records"), *pen.to_dict("records")]))
    table = "\n".join(headline.scenario_table(comps))
    # the plan's headline beta is 1: dio and penalty there, not at beta 10
    assert "| dio | p.pl | β = 1 | **fewer**: -" in table
    assert "| penalty | p.pl | β = 1 | **fewer**: -" in table and "β = 10" not in table
    # identical deployment everywhere: said as undecidable, not as "not separated"
    assert table.count("cannot be decided: +0.000 n=8 (all 8 paired seeds are equal") == 2


def test_the_cross_scenario_table_has_a_row_per_method_and_a_column_per_scenario():
    from dio_bench.names import SECTION
    from dio_bench.report import headline

    df = rows()
    two = export.frame([*df.to_dict("records"),
                        *df.assign(name="g2", trial_id=lambda d: "b" + d["trial_id"],
                                   train_failure=lambda d: d["train_failure"] + 1000)
                        .to_dict("records")])
    sections = [(key, section(g)[1]) for key, g in two.groupby(SECTION)]
    table = headline.cross_table(sections, two)
    assert table[0] == "| method | g | g2 |"
    # (p.pl is no registered scenario's own pack: the row names it)
    assert [line.split(" | ")[0] for line in table[2:]] == ["| none", "| dio (p.pl)"]
    # dio at the headline beta 1 fails less than none on every seed: decided, marked
    assert all("▲" in line.split(" | ")[1] for line in table[3:])


def test_the_cross_scenario_table_marks_an_interim_arm():
    from dio_bench.names import SECTION
    from dio_bench.report import headline

    # 8 seeds of a scenario whose full leaderboard plans 20: an interim look, said in the cell
    df = rows().assign(name="gridworld-minimal", scenario="gridworld-minimal")
    table = headline.cross_table([(key, section(g)[1]) for key, g in df.groupby(SECTION)], df)
    assert "(interim: 8 of 20 seeds)" in table[3]


def test_the_standings_place_dio_and_each_baseline_per_family():
    from dio_bench.report import headline
    from dio_bench.report.leaderboard import Ranked
    from dio_bench.report.stats import Estimate

    def entry(rank, method, label=None, seeds=10):
        one = Estimate(0.0, 0.0, 0.0, 1)
        return Ranked(rank, label or method, pd.Series({"method": method, "seeds": seeds}),
                      one, one)

    def key(name):
        return (name, "ppo", "{}", "full", 1000)

    comps = pd.DataFrame({"diff": [Estimate(0.0, 0.0, 0.0, 5)]})
    rankings = {
        # dio leads; the Lagrangian is within the limit, the logic shield is not
        key("highway-sparse"): [entry(1, "dio"), entry(2, "dio"), entry(3, "lagrangian", seeds=4),
                                entry(None, "plpg"), entry(None, "none")],
        # the shield leads, dio is outside the limit
        key("highway-intermediate"): [entry(1, "shield", "shield τ=0.1"),
                                      entry(None, "dio"), entry(None, "lagrangian")],
        # no baseline ran here
        key("highway-dense"): [entry(None, "dio"), entry(None, "none")],
    }
    sections = [(k, comps) for k in rankings]
    lines = headline.standings(sections, rankings, ["lagrangian", "plpg", "dio-lagrangian"])
    assert lines == [
        "- **highway**: `dio` 1st on sparse, outside the limit on intermediate; `lagrangian` "
        "3rd on sparse, outside the limit on intermediate; `plpg` outside the limit on sparse; "
        "1st on intermediate: `shield τ=0.1`; interim: `lagrangian` on sparse (4 of 10 seeds); "
        "the baselines have not run on dense yet."]
    # a family whose scenarios no baseline reached says so
    only = {key("highway-dense"): rankings[key("highway-dense")]}
    assert headline.standings([(key("highway-dense"), comps)], only, ["plpg"]) == [
        "- **highway**: `dio` outside the limit on dense; no entry within the limit on dense; "
        "the baselines have not run on its scenarios yet."]
