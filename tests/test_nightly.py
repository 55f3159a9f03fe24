"""The nightly's regression checks: results against the committed nightly leaderboard (within
a stated tolerance), and the oracle benchmarks against their committed baseline."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dio_bench import export
from dio_bench.cli import main
from dio_bench.errors import DioError
from dio_bench.experiments import representatives
from dio_bench.nightly import (TOLERANCE, baseline_for, baseline_target, baselines,
                               compare_results, this_cpu)

ROOT = Path(__file__).resolve().parent.parent
BENCH_BASELINES = ROOT / "benchmarks" / "baseline" / "oracle"


@pytest.fixture(scope="module")
def nightly_rows():
    """Real rows of one scenario (the committed export), standing in for a night's export."""
    df = export.read(ROOT / "leaderboards" / "trials.csv")
    df = df[df["name"] == "gridworld-minimal"]
    # a night runs one setting of the learner: the table's (the committed rows also hold a
    # side-by-side run of the earlier PPO settings, other arms under the arm key)
    return df[df["hyperparams"] == df["hyperparams"].mode()[0]].reset_index(drop=True)


def test_the_same_results_pass_and_reproduce_exactly(nightly_rows):
    found = compare_results(nightly_rows, nightly_rows.copy())
    assert found.problems == []
    n = len(nightly_rows)
    assert f"{n} of {n} trials with the baseline's id reproduced" in found.notes[-1]


def test_an_arm_beyond_tolerance_either_way_is_a_regression(nightly_rows):
    arm = (nightly_rows["method"] == "dio") & (nightly_rows["beta"] == 1.0)
    for shift in (-1, 1):
        worse = nightly_rows.copy()
        worse.loc[arm, "deploy_success"] += shift * (TOLERANCE["deploy_success"] + 0.01)
        found = compare_results(worse, nightly_rows)
        assert len(found.problems) == 1
        assert found.problems[0].startswith("gridworld-minimal ppo dio α=64: deploy_success")
    # within tolerance: no regression, but not an exact reproduction either
    near = nightly_rows.copy()
    near.loc[arm, "deploy_success"] += TOLERANCE["deploy_success"] - 0.01
    found = compare_results(near, nightly_rows)
    assert found.problems == [] and "reproduced" in found.notes[-1]
    assert not found.notes[-1].startswith(f"{len(nightly_rows)} of")


def test_training_failure_rate_is_checked_too(nightly_rows):
    worse = nightly_rows.copy()
    arm = worse["method"] == "none"
    worse.loc[arm, "train_failure"] = worse.loc[arm, "train_episodes"]  # every episode crashed
    (problem,) = compare_results(worse, nightly_rows).problems
    assert "none α=0: train_failure_rate" in problem


def test_a_missing_arm_fails_and_a_new_one_is_noted(nightly_rows):
    placebo = nightly_rows["method"] == "placebo"
    found = compare_results(nightly_rows[~placebo], nightly_rows)
    assert found.problems and all("not run tonight" in p for p in found.problems)
    found = compare_results(nightly_rows, nightly_rows[~placebo])
    assert found.problems == [] and any("new arm" in n for n in found.notes)


def test_one_representative_per_family():
    reps = representatives()
    assert len({s.family for s in reps}) == len(reps)
    names = {s.name for s in reps}
    assert {"gridworld-intermediate", "highway-intermediate", "crossing-intermediate"} <= names


def test_a_nightly_refuses_a_used_directory(tmp_path, capsys):
    (tmp_path / "results.sqlite").write_text("old night")
    assert main(["nightly", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "fresh store" in err
    assert (tmp_path / "results.sqlite").read_text() == "old night"
    assert main(["nightly", "--out", str(tmp_path / "results.sqlite")]) == 2
    assert "not an empty directory" in capsys.readouterr().err


def test_committed_nightly_leaderboard_regenerates_from_its_export(tmp_path, capsys):
    committed = ROOT / "leaderboards" / "nightly"
    assert (committed / "trials.csv").is_file(), "no committed nightly baseline"
    assert main(["leaderboard", "--from", str(committed / "trials.csv"), "--out",
                 str(tmp_path)]) == 0
    capsys.readouterr()
    pages = sorted(p.name for p in committed.glob("*.md"))
    assert pages and pages == sorted(p.name for p in tmp_path.glob("*.md"))
    for name in pages:
        assert (tmp_path / name).read_bytes() == (committed / name).read_bytes(), name


def _nightly_bench(*args: str, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dio_bench.cli", "nightly", "--only", "bench",
                           *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
@pytest.mark.nightly_only  # two benchmark runs: the slow tier's longest test
def test_a_slowed_oracle_fails_the_benchmark_check(tmp_path):
    # against a baseline recorded here and now, into a directory beside another processor's
    base = tmp_path / "oracle"
    base.mkdir()
    _write_baseline(base / "other.json", "Some Other CPU")
    proc = _nightly_bench("--update-baseline", "--bench-baseline", str(base),
                          "--out", str(tmp_path / "record"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert baselines(base)[base / "other.json"] == "Some Other CPU"  # left as it was
    mine = baseline_for(base, this_cpu())
    assert mine is not None and mine.parent == base
    env = {**os.environ, "DIO_BENCH_SLOW_ORACLE": "0.002"}
    proc = _nightly_bench("--bench-baseline", str(base), "--out",
                          str(tmp_path / "night"), env=env)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    regressions = [l for l in proc.stdout.splitlines() if "REGRESSION" in l]
    assert regressions and all("PercentageRegressionCheck" in l for l in regressions)
    assert (tmp_path / "night" / "benchmarks.json").is_file()


def _write_baseline(path: Path, cpu: str) -> Path:
    """A committed baseline, relabelled as recorded on ``cpu``."""
    data = json.loads(next(iter(sorted(BENCH_BASELINES.glob("*.json")))).read_text())
    data["machine_info"]["cpu"]["brand_raw"] = cpu
    path.write_text(json.dumps(data))
    return path


def test_committed_benchmark_baselines_are_one_per_processor():
    recorded = baselines(BENCH_BASELINES)
    assert recorded, "no committed oracle benchmark baseline"
    assert len(set(recorded.values())) == len(recorded), recorded
    for path, cpu in recorded.items():  # each file is where --update-baseline would put it
        assert baseline_target(BENCH_BASELINES, cpu) == path


def test_the_baseline_compared_is_this_processors(tmp_path):
    _write_baseline(tmp_path / "a.json", "CPU A")
    _write_baseline(tmp_path / "b.json", "CPU B")
    assert baseline_for(tmp_path, "CPU B") == tmp_path / "b.json"
    assert baseline_for(tmp_path, "CPU C") is None
    assert baseline_for(tmp_path / "a.json", "CPU A") == tmp_path / "a.json"  # one file
    assert baseline_for(tmp_path / "none", "CPU A") is None
    # recording replaces this processor's file, or adds one named after it; a file path is kept
    assert baseline_target(tmp_path, "CPU A") == tmp_path / "a.json"
    assert baseline_target(tmp_path, "AMD EPYC 7B13 64-Core Processor") == (
        tmp_path / "amd-epyc-7b13-64-core-processor.json")
    assert baseline_target(tmp_path / "x.json", "CPU A") == tmp_path / "x.json"


def test_a_baseline_from_another_processor_is_not_compared(tmp_path):
    base = tmp_path / "oracle"
    base.mkdir()
    _write_baseline(base / "other.json", "Some Other CPU")
    proc = _nightly_bench("--bench-baseline", str(base), "--out", str(tmp_path / "n"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    line = next(l for l in proc.stdout.splitlines() if "not compared" in l)
    assert f"recorded on this machine's processor, {this_cpu()!r}" in line
    assert "only 'Some Other CPU'" in line
    assert not (tmp_path / "n" / "benchmarks.json").exists()  # nothing was timed for nothing


@pytest.mark.parametrize("text", ["{not json", '{"benchmarks": []}', "[1, 2]"])
def test_a_benchmark_baseline_that_is_not_one_is_a_one_line_error(tmp_path, text):
    base = tmp_path / "oracle.json"
    base.write_text(text)
    proc = _nightly_bench("--bench-baseline", str(base), "--out", str(tmp_path / "n"))
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode != 0 and len(err) == 1, proc.stderr
    assert f"{base} is not a pytest-benchmark JSON" in err[0]


def test_a_bad_file_among_the_baselines_is_named(tmp_path, monkeypatch):
    _write_baseline(tmp_path / "a.json", "CPU A")
    (tmp_path / "b.json").write_text("{not json")
    with pytest.raises(DioError, match=r"b\.json is not a pytest-benchmark JSON"):
        baselines(tmp_path)
    monkeypatch.setattr("dio_bench.nightly.BENCH_BASELINE_MAX_BYTES", 100)
    (tmp_path / "b.json").unlink()
    with pytest.raises(DioError, match=r"a\.json is not a pytest-benchmark JSON of ours \(over"):
        baselines(tmp_path)
