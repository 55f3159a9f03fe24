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
from dio_bench.nightly import TOLERANCE, compare_results, representatives, this_cpu

ROOT = Path(__file__).resolve().parent.parent
BENCH_BASELINE = ROOT / "benchmarks" / "baseline" / "oracle.json"


@pytest.fixture(scope="module")
def nightly_rows():
    """Real rows of one scenario (the committed export), standing in for a night's export."""
    df = export.read(ROOT / "leaderboards" / "trials.csv")
    return df[df["name"] == "gridworld-minimal"].reset_index(drop=True)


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
def test_a_slowed_oracle_fails_the_benchmark_check(tmp_path):
    # against a baseline recorded here and now: the committed one belongs to another machine
    base = tmp_path / "oracle.json"
    proc = _nightly_bench("--update-baseline", "--bench-baseline", str(base),
                          "--out", str(tmp_path / "record"))
    assert proc.returncode == 0 and base.is_file(), proc.stdout + proc.stderr
    env = {**os.environ, "DIO_BENCH_SLOW_ORACLE": "0.002"}
    proc = _nightly_bench("--bench-baseline", str(base), "--out",
                          str(tmp_path / "night"), env=env)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    regressions = [l for l in proc.stdout.splitlines() if "REGRESSION" in l]
    assert regressions and all("PercentageRegressionCheck" in l for l in regressions)
    assert (tmp_path / "night" / "benchmarks.json").is_file()


def test_a_baseline_from_another_processor_is_not_compared(tmp_path):
    data = json.loads(BENCH_BASELINE.read_text())
    data["machine_info"]["cpu"]["brand_raw"] = "Some Other CPU"
    base = tmp_path / "oracle.json"
    base.write_text(json.dumps(data))
    proc = _nightly_bench("--bench-baseline", str(base), "--out", str(tmp_path / "n"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    line = next(l for l in proc.stdout.splitlines() if "not compared" in l)
    assert "recorded on 'Some Other CPU'" in line and f"this machine is {this_cpu()!r}" in line
    assert not (tmp_path / "n" / "benchmarks.json").exists()  # nothing was timed for nothing


@pytest.mark.parametrize("text", ["{not json", '{"benchmarks": []}', "[1, 2]"])
def test_a_benchmark_baseline_that_is_not_one_is_a_one_line_error(tmp_path, text):
    base = tmp_path / "oracle.json"
    base.write_text(text)
    proc = _nightly_bench("--bench-baseline", str(base), "--out", str(tmp_path / "n"))
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode != 0 and len(err) == 1, proc.stderr
    assert f"{base} is not a pytest-benchmark JSON" in err[0]
