"""What a plan still needs (`--dry-run`): counts, and prices from the finished trials."""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest

from dio_bench.cli import main
from dio_bench.experiments import plan
from dio_bench.experiments.estimate import estimate, format_estimate
from dio_bench.export import compact


def _finished(specs, wall_s: float) -> pd.DataFrame:
    """Export rows (the columns a plan's key and a price read) of finished ``specs``."""
    return pd.DataFrame([{
        "trial_id": s.trial_id, "name": s.name, "family": s.family, "method": s.method,
        "algo": s.algo, "frames": s.frames, "wall_s": wall_s, "alpha": s.alpha, "tau": s.tau,
        "seed": s.seed, "deploy_episodes": s.deploy_episodes,
        "hyperparams": compact(s.hyperparams),
        "rules": s.rules.rsplit("/", 1)[-1] if s.rules else ""} for s in specs])


def by_id(finished: pd.DataFrame):
    ids = set(finished["trial_id"])
    return lambda s: s.trial_id in ids


def test_pending_trials_are_priced_by_the_most_similar_finished_ones():
    specs = plan("gridworld-intermediate", alphas=[0, 64], methods=["dio", "penalty"], seeds=4,
                 budget="smoke")
    none = [s for s in specs if s.method == "none"]
    dio = [s for s in specs if s.method == "dio"]
    # two finished none trials at 10 s and one finished dio trial at 40 s
    finished = pd.concat([_finished(none[:2], 10.0), _finished(dio[:1], 40.0)])
    [line] = estimate(specs, finished, by_id(finished))
    assert (line.planned, line.done, line.pending) == (12, 3, 9)
    # pending: 2 none (10 s each, by arm), 3 dio (40 s, by arm), 4 penalty (by the setting's
    # median over all its finished trials: median(10, 10, 40) = 10)
    assert line.seconds == pytest.approx(2 * 10 + 3 * 40 + 4 * 10)
    assert line.basis == "arm+setting" and line.unpriced == 0


def test_an_unseen_setting_is_priced_per_frame_from_its_family_or_not_at_all():
    small = plan("gridworld-intermediate", alphas=[0], seeds=2, budget="smoke")
    large = plan("gridworld-large", alphas=[0], seeds=2, budget="smoke", frames=4 * small[0].frames)
    [line] = estimate(large, _finished(small, 10.0), by_id(_finished(small, 10.0)))
    assert line.basis == "family" and line.seconds == pytest.approx(2 * 40.0)
    [line] = estimate(large, _finished(small, 10.0).iloc[0:0], lambda s: False)
    assert line.seconds is None and line.unpriced == 2
    text = format_estimate([line], workers=2)
    assert "unknown" in text and "plus 2 trial(s) with no finished trial" in text


def test_the_time_left_is_shared_by_the_workers():
    specs = plan("gridworld-intermediate", alphas=[0], seeds=4, budget="smoke")
    lines = estimate(specs, _finished(specs[:1], 600.0), by_id(_finished(specs[:1], 600.0)))
    assert "≈ 30 min at 1 workers" in format_estimate(lines, 1)  # 3 pending × 10 min
    assert "≈ 15 min at 2 workers" in format_estimate(lines, 2)
    assert "total: 4 trials, 1 done, 3 pending" in format_estimate(lines, 2)


def test_dry_run_trains_nothing_and_creates_no_store(tmp_path, capsys):
    results = tmp_path / "r.sqlite"
    assert main(["run", "gridworld-intermediate", "--budget", "smoke", "--seeds", "2",
                 "--methods", "dio", "penalty", "--results", str(results), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "gridworld-intermediate" in out and "total: 6 trials, 0 done, 6 pending" in out
    assert not results.exists()
    assert main(["paper", "--budget", "smoke", "--results", str(results),
                 "--export", str(tmp_path / "t.csv"), "--out", str(tmp_path / "p"),
                 "--dry-run"]) == 0
    assert "pending" in capsys.readouterr().out
    assert not results.exists() and not (tmp_path / "p").exists()


def test_paper_only_runs_part_of_the_plan(tmp_path, capsys):
    from dio_bench import experiments

    xl = sum(c.scenario.name == "gridworld-xl" for c in experiments.cells("paper", "smoke"))
    args = ["paper", "--budget", "smoke", "--results", str(tmp_path / "r.sqlite"),
            "--export", str(tmp_path / "t.csv"), "--dry-run"]
    assert main([*args, "--only", "gridworld-xl"]) == 0
    out = capsys.readouterr().out
    assert f"total: {xl} trials, 0 done, {xl} pending" in out and "gridworld-large" not in out
    proc = subprocess.run([sys.executable, "-m", "dio_bench.cli", *args, "--only", "crossing"],
                          capture_output=True, text=True, timeout=120)
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert "--only: 'crossing' is not in the paper's plan (its scenarios: gridworld-intermediate" \
        in err[0]


def test_the_leaderboard_index_says_what_each_full_leaderboard_still_needs():
    from dio_bench.report.publish import coverage

    specs = plan("gridworld-intermediate", budget="full", methods=["dio", "penalty", "placebo"])
    done = _finished(specs[:4], 100.0).assign(budget="full")
    lines = coverage(done)
    row = next(ln for ln in lines if ln.startswith("| gridworld-intermediate |"))
    # 20 seeds × (none + 3 methods × 3 weights + the 3 unweighted baselines); the 256 pending
    # at 100 s over 2 workers
    left = f"≈ {256 * 100 / 2 / 3600:.1f} h"
    assert row == f"| gridworld-intermediate | 260 | 4 | 256 | {left} | arm+setting |"
    # a setting never run is priced per frame from its family, and the line says so
    assert next(ln for ln in lines if ln.startswith("| gridworld-large |")).endswith("| family |")
    # every registered scenario has its line, whether or not any of its trials ran
    assert sum(ln.startswith("| crossing-") for ln in lines) == 3

