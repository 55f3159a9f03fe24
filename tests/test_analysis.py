"""``dio_bench.results``: a store or an export as pandas DataFrames."""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest

import dio_bench
from dio_bench import DioError, results
from dio_bench.analysis import CURVE_COLUMNS, EPISODE_COLUMNS
from dio_bench.export import COLUMNS


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dio_bench.cli", *args], capture_output=True,
                          text=True, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """A real smoke store (two arms, one seed, three deployment episodes each) and its export."""
    root = tmp_path_factory.mktemp("analysis")
    store, csv = root / "store.sqlite", root / "trials.csv"
    proc = run_cli("run", "gridworld-intermediate", "--budget", "smoke", "--frames", "2048",
                   "--deploy-episodes", "3", "--seeds", "1", "--alphas", "0", "1",
                   "--results", str(store), "--leaderboards", str(root / "lb"),
                   "--no-progress", cwd=root)
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("export", "--results", str(store), "--out", str(csv))
    assert proc.returncode == 0, proc.stderr
    return store, csv


def test_results_of_a_store(smoke):
    store, _ = smoke
    r = results(store)
    assert dio_bench.results is results
    assert len(r.trials) == 2 and list(r.trials.columns[:len(COLUMNS)]) == COLUMNS
    assert sorted(r.trials["alpha"]) == [0.0, 1.0]
    assert sorted(r.trials["method"]) == ["dio", "none"]
    # three deployment episodes per trial, each with its trial's identity columns
    assert len(r.episodes) == 6 and list(r.episodes.columns[:len(EPISODE_COLUMNS)]) == \
        EPISODE_COLUMNS
    assert set(r.episodes["outcome"]) <= {"success", "failure", "timeout"}
    per_trial = r.episodes.groupby("trial_id")["outcome"].apply(lambda o: (o == "success").mean())
    expected = r.trials.set_index("trial_id")["deploy_success"]
    assert per_trial.sort_index().tolist() == pytest.approx(expected.sort_index().tolist())
    # training curves: the checkpoints of every trial, cumulative counts up to the budget
    assert list(r.curves.columns) == CURVE_COLUMNS
    last = r.curves.groupby("trial_id")["frames"].max()
    assert (last == 2048).all() and len(last) == 2
    trials, episodes = r  # unpacks as a pair
    assert trials is r.trials and episodes is r.episodes


def test_results_of_an_export(smoke):
    store, csv = smoke
    from_store, from_csv = results(store), results(csv)
    assert sorted(from_csv.trials["trial_id"]) == sorted(from_store.trials["trial_id"])
    cols = ["trial_id", "alpha", "train_failure", "deploy_success", "deploy_return"]
    a = from_store.trials[cols].sort_values("trial_id").reset_index(drop=True)
    b = from_csv.trials[cols].sort_values("trial_id").reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    # an export keeps no episodes nor curves: empty frames with the same columns
    assert from_csv.episodes.empty and list(from_csv.episodes.columns) == EPISODE_COLUMNS
    assert from_csv.curves.empty and list(from_csv.curves.columns) == CURVE_COLUMNS


def test_bad_paths_are_one_line_errors(tmp_path):
    with pytest.raises(DioError, match="no results at"):
        results(tmp_path / "missing.sqlite")
    not_csv = tmp_path / "x.csv"
    not_csv.write_text("a,b\n1,2\n")
    with pytest.raises(DioError, match="not a dio-bench export"):
        results(not_csv)
    garbage = tmp_path / "g.sqlite"
    garbage.write_bytes(b"garbage" * 1000)
    with pytest.raises(DioError, match="g.sqlite"):
        results(garbage)
