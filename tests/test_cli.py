"""Bad input: a one-line error naming the cause and exit status 2, never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dio_bench.cli import main
from dio_bench.scenarios import rule_pack


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dio_bench.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def test_list_shows_scenarios_budgets_and_rule_packs(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("gridworld-minimal", "gridworld-intermediate", "gridworld-dense",
                 "gridworld-large", "gridworld-paper", "gridworld-xl", "smoke", "nightly",
                 "full", "dynamic_obstacles.pl", "dynamic_obstacles_progress.pl"):
        assert name in out


def test_unknown_scenario_suggests_the_nearest(tmp_path):
    line = one_line_error(run_cli("run", "gridworld-intermediat", "--results", str(tmp_path / "r")))
    assert "unknown scenario 'gridworld-intermediat'" in line and "gridworld-intermediate" in line


@pytest.mark.parametrize("args, expect", [
    (["--alphas", "0", "-1"], "weights must be >= 0"),
    (["--betas", "nan"], "weights must be >= 0"),
    (["--alphas", "1", "--betas", "1"], "not allowed with argument"),
    (["--methods", "magic"], "unknown method 'magic'"),
    (["--algo", "sac"], "unknown algorithm 'sac'"),
    (["--hyperparams", "learning_rate"], "KEY=VALUE"),
    (["--hyperparams", "nonsense=1"], "no hyperparameter 'nonsense'"),
    (["--budget", "huge"], "unknown budget 'huge'"),
    (["--seeds", "0"], "argument --seeds: must be in 1..100,000, got 0"),
    (["--frames", "-5"], "argument --frames: must be in 1.."),
    (["--densities", "1.5"], "outside gridworld's range"),
    (["--workers", "0"], "argument --workers: must be in 1.."),
    (["--bogus"], "unrecognized arguments: --bogus"),
    (["--alphas", "x"], "invalid number"),
    # refused at the flag, before anything trains (a trial whose record cannot be stored
    # would be trained again by every rerun)
    (["--betas", "inf"], "weights must be finite"),
    (["--alphas", "1e309"], "weights must be finite"),
    (["--hyperparams", "gamma=.nan"], "gamma: nan is not a finite number"),
    (["--hyperparams", "KEY=2026-01-01"], "KEY: a date is not a setting"),
    (["--hyperparams", "a=[&x [1, 2], *x]"], "anchors and aliases are not read"),
    (["--frames", str(2**64)], "argument --frames: must be in 1.."),
    (["--rules", "/dev/zero"], "larger than a rule pack may be"),
])
def test_bad_run_arguments(tmp_path, args, expect):
    line = one_line_error(run_cli("run", "gridworld-intermediate", "--results",
                                  str(tmp_path / "r.sqlite"), *args))
    assert expect in line


def test_an_unknown_paper_budget_names_the_experiment_not_a_family(tmp_path):
    line = one_line_error(run_cli("paper", "--budget", "huge", "--results",
                                  str(tmp_path / "r.sqlite")))
    assert "unknown budget 'huge' for the 'paper' experiment" in line
    assert "gridworld" not in line


def test_malformed_rule_pack_names_file_and_line(tmp_path):
    pack = tmp_path / "bad.pl"
    pack.write_text("dio_label(crash, -1).\ncrash :- a\nb.\n")
    line = one_line_error(run_cli("run", "gridworld-intermediate", "--rules", str(pack),
                                  "--results", str(tmp_path / "r.sqlite")))
    assert f"{pack}:3:" in line


def test_unwritable_and_corrupt_results(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    line = one_line_error(run_cli("run", "gridworld-intermediate", "--results",
                                  str(blocker / "r.sqlite"), "--frames", "8"))
    assert "results store" in line
    corrupt = tmp_path / "c.sqlite"
    corrupt.write_bytes(b"garbage" * 1000)
    line = one_line_error(run_cli("leaderboard", "--results", str(corrupt), "--out",
                                  str(tmp_path / "lb")))
    assert "c.sqlite" in line


def test_leaderboard_without_store(tmp_path):
    line = one_line_error(run_cli("leaderboard", "--results", str(tmp_path / "none.sqlite")))
    assert "no results store" in line


def test_unknown_command():
    proc = run_cli("frobnicate")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_an_experiment_runs_by_name_with_its_own_grid(tmp_path, capsys):
    """`dio-bench run EXPERIMENT` plans the experiment's data; --seeds and --budget apply, a
    flag that shapes the grid is refused in one line."""
    args = ["run", "leaderboard", "--results", str(tmp_path / "r.sqlite"), "--dry-run"]
    assert main([*args, "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    # every registered scenario's full leaderboard, one seed of each arm
    assert "gridworld-intermediate" in out and "crossing-dense" in out and "highway-sparse" in out
    # (none + 3 methods at the budget's 3 weights + the 3 unweighted baselines) x 12 scenarios
    # ... less the weights a scenario's budget lacks
    assert "total: 141 trials, 0 done, 141 pending" in out
    err = one_line_error(run_cli(*args, "--methods", "dio"))
    assert "--methods does not apply to an experiment" in err
    assert "unknown budget 'huge' for the 'leaderboard' experiment" in one_line_error(
        run_cli(*args, "--budget", "huge"))


def test_a_missing_export_is_an_error_and_the_index_is_untouched(tmp_path):
    out = tmp_path / "lb"
    out.mkdir()
    index = out / "README.md"
    index.write_text("the committed index\n")
    err = one_line_error(run_cli("leaderboard", "--from", str(tmp_path / "MISSING.csv"),
                                 "--out", str(out)))
    assert "no export at" in err and index.read_text() == "the committed index\n"


def test_an_export_row_with_a_nul_is_one_line(tmp_path):
    from dio_bench import export

    rows = export.read(__import__("pathlib").Path(__file__).resolve().parent.parent
                       / "leaderboards" / "nightly" / "trials.csv")
    text = export.to_text(rows).replace("gridworld-intermediate", "gridworld-inter\x00mediate", 1)
    bad = tmp_path / "nul.csv"
    bad.write_text(text)
    err = one_line_error(run_cli("leaderboard", "--from", str(bad), "--out", str(tmp_path / "o")))
    assert str(bad) in err and ("NUL" in err or "not a plain name" in err)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, expect", [
    (["bench", "--rules", "rules/dynamic_obstacles.pl"], "--rules and --scenario go together"),
    (["bench", "--scenario", "gridworld-intermediate"], "--rules and --scenario go together"),
    (["bench", "--rules", "nope.pl", "--scenario", "gridworld-intermediate"],
     "nope.pl: cannot read rule pack"),
    (["bench", "--rules", "rules/dynamic_obstacles.pl", "--scenario", "gridworld-nope"],
     "unknown scenario 'gridworld-nope'"),
])
def test_bench_pack_bad_input(args, expect):
    line = one_line_error(run_cli(*args, cwd=Path(__file__).parents[1]))
    assert expect in line


def test_engine_path_names_the_way_the_engine_answered():
    from dio_bench.bench import engine_path
    from dio_bench.oracle import Oracle

    declared = Oracle.from_file(rule_pack("dynamic_obstacles.pl")).pack
    assert engine_path(declared, {}) == "one circuit per key over the declared universe"
    assert engine_path(declared, {"limit_exceeded": 1}).startswith("per-state circuits")
    assert engine_path(declared, {"fallbacks": 3}).endswith("reference engine for 3 states")
    assert engine_path(declared, {"limit_exceeded": 1, "part_states": 9}).startswith(
        "one circuit per key and label group, annotated disjunctions as coins")
    assert engine_path(declared, {"fallbacks": 3, "deferred": 2}).endswith(
        "reference engine for 3 states (2 of them first sightings of their circuit)")
    bare = Oracle.from_string("dio_label(crash, -1).\n0.1::crash.\n").pack
    assert engine_path(bare, {}) == "one circuit per fact set (no declared universe)"
