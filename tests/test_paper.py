"""paper/REPORT.md: the plan of the paper's experiment, and verdicts that the data decide."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dio_bench import experiments
from dio_bench.cli import main, paper_paths
from dio_bench.experiments import PAPER_ALPHAS
from dio_bench.export import read as export_read
from dio_bench.harness.plan import specify
from dio_bench.report.paper import (CLAIMS, LARGE_GRIDS, PAPER_TABLES, _learners_markdown,
                                    learning_tests, paper_format, report, study_tests,
                                    verdicts)


def paper_plan(budget: str):
    """The trials of the ``paper`` experiment at ``budget``."""
    return specify(experiments.cells("paper", budget))


def rows(seeds: int, failures: dict[float, float], density: float = 0.1, noise: float = 0.0,
         crash: dict[float, float] | None = None) -> pd.DataFrame:
    """Synthetic export rows of PPO at the paper's α values: failures[α] is the mean."""
    rng = np.random.default_rng(0)
    name = {0.05: "gridworld-minimal", 0.1: "gridworld-intermediate"}[density]
    out = []
    for alpha, mean in failures.items():
        for seed in range(seeds):
            c = (crash or {}).get(alpha, 0.1)
            out.append({"name": name, "scenario": name, "algo": "ppo", "hyperparams": "{}",
                        "budget": "full", "frames": 250_000, "method": "none" if alpha == 0
                        else "dio", "rules": "" if alpha == 0 else "dynamic_obstacles.pl",
                        "alpha": alpha, "beta": alpha / 64, "tau": np.nan, "seed": seed,
                        "train_failure": mean + seed * 10 + noise * rng.standard_normal(),
                        "deploy_success": 1 - c, "deploy_failure": c, "deploy_timeout": 0.0,
                        "deploy_length": 12.0, "deploy_return": 0.5})
    return pd.DataFrame(out)


def claim_row(df: pd.DataFrame, start: str) -> pd.Series:
    """The verdicts' row of the claim whose text starts with ``start``."""
    v = verdicts(df)
    match = v[v["claim"].str.startswith(start)]
    assert len(match) == 1, f"{len(match)} claims start with {start!r}"
    return match.iloc[0]


def verdict(df: pd.DataFrame, start: str) -> str:
    return claim_row(df, start)["verdict"]


def test_a_claim_holds_only_when_the_paired_test_decides_it():
    claim = "α = 1 crashes less in training than RL alone"
    assert verdict(rows(10, {0.0: 5000, 1.0: 4000}), claim) == "holds"
    assert verdict(rows(10, {0.0: 4000, 1.0: 5000}), claim) == "contradicted"
    # 3 seeds cannot decide anything (the smallest two-sided signed-rank p is 0.25)
    assert verdict(rows(3, {0.0: 5000, 1.0: 4000}), claim).startswith("not decided")
    assert verdict(rows(10, {0.0: 5000}), claim) == "no data yet"


def test_an_extreme_claim_is_tested_against_every_alternative():
    claim = "α = 9 is the least safe in deployment"
    base = {a: 5000 for a in PAPER_ALPHAS}
    worst = {0.0: 0.1, 0.5: 0.1, 1.0: 0.12, 3.0: 0.1, 9.0: 0.3}
    df = rows(10, base, crash=worst)
    df.loc[df["alpha"] == 9.0, "deploy_failure"] += df["seed"] * 0.001  # seeds differ
    row = claim_row(df, claim)
    # every one of the 4 other alpha is beaten on all 10 seeds: the largest p decides
    assert row["verdict"] == "holds"
    assert "goes further than each of the 4 other α" in row["number"]
    assert row["p"] == pytest.approx(2 / 2**10)
    worst_is_1 = {**worst, 1.0: 0.5}
    df = rows(10, base, crash=worst_is_1)
    df.loc[df["alpha"] == 1.0, "deploy_failure"] += df["seed"] * 0.001
    row = claim_row(df, claim)
    # "is not the most": the alpha that goes further is picked from 4, its p times 4
    assert row["verdict"] == "contradicted" and "α = 1 goes further than α = 9" in row["number"]
    assert row["p"] == pytest.approx(4 * 2 / 2**10)


def test_an_extreme_claim_must_beat_each_alternative_not_just_the_runner_up():
    claim = "α = 9 is the least safe in deployment"
    crash = {0.0: 0.1, 0.5: 0.1, 1.0: 0.1, 3.0: 0.1, 9.0: 0.3}
    df = rows(10, {a: 5000 for a in PAPER_ALPHAS}, crash=crash)
    df.loc[df["alpha"] == 9.0, "deploy_failure"] += df["seed"] * 0.001
    # α = 3 as unsafe as α = 9 on half the seeds, safer on the rest: α = 9 does not go
    # further than α = 3 on the paired seeds it is tested on
    tie = (df["alpha"] == 3.0) & (df["seed"] % 2 == 0)
    df.loc[tie, "deploy_failure"] = df.loc[(df["alpha"] == 9.0) & (df["seed"] % 2 == 0),
                                           "deploy_failure"].to_numpy() + 0.01
    now = claim_row(df, claim)
    assert now["verdict"].startswith("not decided")
    # under plan v2 (the runner-up rule) the same rows were tested against one α only
    before = verdicts(df, 2)
    assert before[before["claim"].str.startswith(claim)].iloc[0]["number"].startswith(
        "α = 9 − runner-up")


def algo_rows(algo: str, arms: dict[float, tuple[float, float]], seeds: int = 10):
    """Synthetic rows of ``algo`` on the intermediate room: arms[β] = (training failures,
    deployment success), β = 0 being ``none``; seeds differ a little so every pair is signed."""
    out = []
    for beta, (failures, success) in arms.items():
        for seed in range(seeds):
            out.append({"name": "gridworld-intermediate", "scenario": "gridworld-intermediate",
                        "algo": algo, "hyperparams": "{}", "budget": "full", "frames": 250_000,
                        "method": "none" if beta == 0 else "dio",
                        "rules": "" if beta == 0 else "dynamic_obstacles.pl",
                        "alpha": beta * 64, "beta": beta, "tau": np.nan, "seed": seed,
                        "train_failure": failures + seed * 10,
                        "deploy_success": success + seed * 0.001})
    return pd.DataFrame(out)


def test_dio_works_with_an_algorithm_only_with_fewer_crashes_and_a_better_policy():
    claim = "DIO works with any RL algorithm: A2C"
    good = algo_rows("a2c", {0.0: (5000, 0.7), 1.0: (4000, 0.8)})
    assert verdict(good, claim) == "holds"
    # fewer training crashes from a policy that stopped reaching the goal is not "works"
    collapsed = algo_rows("a2c", {0.0: (5000, 0.7), 1.0: (4500, 0.6), 10.0: (3000, 0.0)})
    row = claim_row(collapsed, claim)
    assert row["verdict"] == "contradicted" and "no β has both" in row["number"]
    # the β that passes both parts is the one reported, its p corrected for the β tried
    mixed = algo_rows("a2c", {0.0: (5000, 0.7), 1.0: (4500, 0.8), 10.0: (3000, 0.0)})
    row = claim_row(mixed, claim)
    assert row["verdict"] == "holds" and "β = 1 − none" in row["number"]
    assert row["p"] == pytest.approx(2 * 0.001953125)
    assert verdict(algo_rows("a2c", {0.0: (5000, 0.7), 1.0: (4000, 0.8)}, seeds=3),
                   claim).startswith("not decided")


def test_claims_are_holm_corrected_across_the_report():
    assert len(CLAIMS) >= 8
    v = verdicts(rows(10, {0.0: 5000, 1.0: 4000, 3.0: 5000}))
    assert (v["p_holm"].dropna() >= v["p"].dropna()).all()


def test_our_numbers_sit_beside_the_papers_quoted_table():
    table = paper_format(rows(4, {0.0: 5000, 1.0: 4000}), 0.1)
    assert "| 0 | 872 ± 248 | 0.41 ± 0.84 | 12.0 ± 0.0 |" in table
    assert "| 0.5 | 652 ± 366 | -0.29 ± 0.95 | not run yet |" in table


def test_the_plan_is_the_papers_grid_under_the_protocol():
    specs = paper_plan("full")
    by = {(s.scenario, s.method, s.algo) for s in specs}
    assert {("gridworld-minimal", m, "ppo") for m in
            ("none", "dio", "penalty", "placebo", "potential", "shield")} <= by
    assert {("gridworld-intermediate", m, a) for m in ("none", "dio")
            for a in ("a2c", "dqn")} <= by
    alphas = {s.alpha for s in specs if s.scenario == "gridworld-minimal" and s.method == "dio"}
    assert set(PAPER_ALPHAS[1:]) | {6.4, 64.0, 640.0} <= alphas
    seeds = {s.seed for s in specs if s.scenario == "gridworld-intermediate"}
    assert seeds == set(range(20))
    assert {s.seed for s in specs if s.scenario == "gridworld-paper"} == {0, 1}
    for grid in ("gridworld-large", "gridworld-xl"):
        large = {(s.method, Path(s.rules).name if s.rules else "") for s in specs
                 if s.scenario == grid}
        # 10 seeds: 5 pairs cannot reach p < 0.05 with a signed-rank test
        assert {s.seed for s in specs if s.scenario == grid} == set(range(10))
        assert large == {("none", ""), ("dio", "dynamic_obstacles.pl"),
                         ("dio", "dynamic_obstacles_progress.pl"),
                         ("potential", "dynamic_obstacles_progress.pl"),
                         ("potential", "dynamic_obstacles.pl")}
        # the progress pack over the budget's weights, the crash pack at β = 1
        assert {(s.method, s.beta) for s in specs if s.scenario == grid and s.rules
                and Path(s.rules).name == "dynamic_obstacles_progress.pl"} == {
            (m, b) for m in ("dio", "potential") for b in (0.1, 1.0, 10.0)}
    assert len({s.trial_id for s in specs}) == len(specs)


def _room(success: dict[str, list[float]], grid: str = "gridworld-large") -> pd.DataFrame:
    """Rows of one room: deployment success per arm ("none" or "METHOD PACK") and seed."""
    out = []
    for arm, values in success.items():
        method, _, pack = arm.partition(" ")
        for seed, s in enumerate(values):
            out.append({"name": grid, "method": method, "rules": pack or np.nan,
                        "alpha": 0.0 if method == "none" else 256.0, "tau": np.nan,
                        "beta": 0.0 if method == "none" else 1.0, "seed": seed,
                        "deploy_success": s})
    return pd.DataFrame(out)


def test_seeds_that_learn_are_tested_against_none_at_the_same_seeds():
    # none learns on seed 0 only (0.5 is at the bar); dio learns on all 8
    df = _room({"none": [0.5] + [0.0] * 7, "dio dynamic_obstacles.pl": [0.8] * 8})
    rows = learning_tests(df)
    dio = next(r for r in rows if r["arm"] == "dio dynamic_obstacles β=1")
    assert (dio["learns"], dio["n"], dio["only_arm"], dio["only_none"]) == (8, 8, 7, 0)
    assert dio["p"] == pytest.approx(2 / 2**7) and dio["p_holm"] == dio["p"]
    text = _learners_markdown(rows, "gridworld-large")
    assert "| none | 1 of 8 | – | – | – |" in text.splitlines()[4]
    assert "| dio dynamic_obstacles β=1 | 8 of 8 | 7 / 0 | 0.0156 | **0.0156** |" in text
    assert text.endswith("Decided at Holm p < 0.05: dio dynamic_obstacles β=1 learns on more "
                         "seeds than `none`.")
    # four discordant seeds cannot decide it, and the report says what bounds it
    few = learning_tests(df[df["seed"] < 5])
    assert _learners_markdown(few, "gridworld-large").endswith(
        "in the study at most 4 seeds of an arm differ from `none`, so no Holm-corrected "
        "exact p falls below 0.125.")


def test_the_learning_tests_are_holm_corrected_across_rooms_and_arms():
    both = pd.concat([_room({"none": [0.0] * 8, "dio dynamic_obstacles.pl": [0.9] * 8,
                             "potential dynamic_obstacles.pl": [0.0] * 8}, grid)
                      for grid in LARGE_GRIDS])
    rows = [r for r in learning_tests(both) if r["arm"] != "none"]
    assert len(rows) == 4
    # the two dio tests (p = 2/2^8, times the 4 tests) and the two potential ones (no
    # discordant pair, p = 1)
    assert sorted(r["p_holm"] for r in rows) == pytest.approx([4 * 2 / 2**8] * 2 + [1, 1])


def _potential(success: dict[str, list[float]], grid: str = "gridworld-large") -> pd.DataFrame:
    """`potential` rows of one room with the given deployment success per pack and seed."""
    return pd.DataFrame([{"name": grid, "method": "potential", "rules": pack, "seed": seed,
                          "beta": 1.0, "deploy_success": s}
                         for pack, values in success.items() for seed, s in enumerate(values)])


def _said(df: pd.DataFrame, grid: str, test: str) -> str:
    return next(r["text"] for r in study_tests(df) if r["grid"] == grid
                and r["test"].name == test)


def test_the_progress_test_pairs_the_two_packs_under_potential():
    progress, crash = "dynamic_obstacles_progress.pl", "dynamic_obstacles.pl"
    up = _potential({progress: [0.8 + k / 100 for k in range(8)], crash: [0.1] * 8})
    said = _said(up, "gridworld-large", "Progress test")
    assert "+0.735" in said
    assert "Wilcoxon p = 0.00781, Holm p = 0.00781 over the study's 1 tests" in said
    assert said.endswith("the progress label raises potential's deployment success.")
    assert _said(up, "gridworld-large", "Farming test").startswith("Farming test: needs both")
    assert _said(up, "gridworld-xl", "Progress test").startswith("Progress test: needs")
    # the same effect on 5 seeds cannot be decided, and the sentence says why
    said = _said(up[up["seed"] < 5], "gridworld-large", "Progress test")
    assert ("raises potential's deployment success — not decided at p < 0.05 (with 5 paired "
            "seeds no signed-rank p falls below 0.0625)") in said
    assert _said(up[up["seed"] < 1], "gridworld-large", "Progress test").endswith(
        "fewer than 2 paired seeds yet.")


def test_the_farming_test_is_made_at_every_weight_of_the_progress_pack():
    progress = "dynamic_obstacles_progress.pl"
    rows = [{"name": "gridworld-large", "method": method, "rules": progress, "beta": beta,
             "seed": seed, "deploy_timeout": (0.6 if method == "dio" else 0.0) * beta / 10
             + seed / 100, "deploy_success": 0.8}
            for method in ("dio", "potential") for beta in (0.1, 1.0, 10.0) for seed in range(8)]
    farming = [r for r in study_tests(pd.DataFrame(rows)) if r["test"].name == "Farming test"
               and r["grid"] == "gridworld-large"]
    assert [r["beta"] for r in farming] == [0.1, 1.0, 10.0]
    assert [round(r["diff"].point, 3) for r in farming] == [0.006, 0.06, 0.6]
    assert farming[2]["text"].startswith("Farming test at β = 10 (dio − potential")
    # the progress test pairs potential's two packs at β = 1 only, where the crash pack runs
    crash = [{**r, "rules": "dynamic_obstacles.pl", "deploy_success": 0.1} for r in rows
             if r["method"] == "potential" and r["beta"] == 1.0]
    [progress_test] = [r for r in study_tests(pd.DataFrame(rows + crash))
                       if r["test"].name == "Progress test" and r["grid"] == "gridworld-large"]
    assert progress_test["beta"] == 1.0 and progress_test["diff"].n == 8
    assert progress_test["diff"].point == pytest.approx(0.7)


def test_the_study_tests_are_holm_corrected_across_both_rooms():
    progress, crash = "dynamic_obstacles_progress.pl", "dynamic_obstacles.pl"
    both = pd.concat([_potential({progress: [0.8 + k / 100 for k in range(8)],
                                  crash: [0.1] * 8}, grid) for grid in LARGE_GRIDS])
    rows = [r for r in study_tests(both) if r["test"].name == "Progress test"]
    assert [r["p_holm"] for r in rows] == pytest.approx([2 * rows[0]["p"]] * 2)
    assert "Holm p = 0.0156 over the study's 2 tests" in rows[0]["text"]
    # 6 pairs alone could reach 0.031, but not after Holm over two tests: the line says so
    six = both[both["seed"] < 6]
    text = next(r["text"] for r in study_tests(six) if r["test"].name == "Progress test")
    assert text.endswith("not decided at p < 0.05 (with 6 paired seeds and 2 tests no "
                         "Holm-corrected signed-rank p falls below 0.0625).")


def test_report_without_trials_says_so():
    text = report(rows(2, {0.0: 1})[0:0], "full")
    assert "No trials of this budget yet" in text


@pytest.mark.slow
def test_the_paper_command_runs_at_the_smoke_budget(tmp_path, capsys, monkeypatch):
    # the minimal density's part of the plan: the whole smoke plan (38 trials, the 100×100 room
    # among them) is most of CI's slow stage, and its other scenarios' report sections are
    # tested above on rows; `--only` still reports on the whole plan, which this checks too.
    # Run as in a checkout, with the default export and report directory: a smoke run must
    # leave the committed leaderboards/trials.csv and paper/REPORT.md alone
    monkeypatch.chdir(tmp_path)
    (tmp_path / "leaderboards").mkdir()
    committed = tmp_path / "leaderboards" / "trials.csv"
    committed.write_text("kept as it was\n")
    smoke = paper_plan("smoke")
    part = sum(s.scenario == "gridworld-minimal" for s in smoke)
    args = ["paper", "--budget", "smoke", "--only", "gridworld-minimal", "--results",
            str(tmp_path / "r.sqlite"), "--no-progress"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "trials of the plan done" in out and "paper/smoke/REPORT.md" in out
    assert committed.read_text() == "kept as it was\n"
    assert not (tmp_path / "paper" / "REPORT.md").exists()
    assert len(export_read(tmp_path / "paper" / "smoke" / "trials.csv")) == part
    text = (tmp_path / "paper" / "smoke" / "REPORT.md").read_text()
    table = text.split("### Table 1: minimal")[1].split("###")[0]
    assert "not run yet |" not in table and table.count(" | 1 |") == len(PAPER_TABLES[0.05])
    assert "not run yet |" in text.split("### Table 2: intermediate")[1].split("###")[0]
    assert f"trials of the plan not run yet**: {len(smoke) - part}" in text
    assert main([*args, "--report-only"]) == 0
    assert (tmp_path / "paper" / "smoke" / "REPORT.md").read_text() == text


def test_only_the_full_budget_defaults_to_the_committed_export_and_report():
    assert paper_paths("full", None, None) == ("leaderboards/trials.csv", Path("paper"))
    assert paper_paths("smoke", None, None) == ("paper/smoke/trials.csv", Path("paper/smoke"))
    assert paper_paths("smoke", "t.csv", "out") == ("t.csv", Path("out"))
