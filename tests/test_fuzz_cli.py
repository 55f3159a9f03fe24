"""Random command lines: each gives a working command or a one-line error with exit status 2,
never a traceback. (Training is replaced by a no-op sweep: argument handling is under test.)"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dio_bench.cli import main

FLAGS = ["--alphas", "--betas", "--methods", "--algo", "--tau", "--hyperparams", "--seeds",
         "--budget", "--frames", "--deploy-episodes", "--densities", "--rules", "--engine",
         "--workers", "--executor", "--results", "--export", "--from", "--out", "--training",
         "--states", "--no-figures", "--no-progress", "--trust-rules", "--trials", "--seed",
         "--kind", "--dir", "--bogus"]
VALUES = ["0", "1", "-1", "64", "0.5", "nan", "inf", "x", "paper", "dio", "penalty", "placebo",
          "potential", "shield", "none", "ppo", "a2c", "dqn", "sac", "smoke", "full", "huge",
          "learning_rate=0.001", "n_steps=0", "batch_size=x", "=", "gridworld", "highway-dense",
          "crossing-minimal", "1.5", "local", "ray", "compiled", "reference", "/nonexistent/x",
          "", " ", "é", "--", "-"]
COMMANDS = ["run", "list", "export", "leaderboard", "bench", "submit", "verify", "new",
            "frobnicate"]
SCENARIOS = ["gridworld-intermediate", "gridworld", "highway-sparse", "nope", "crossing"]


@pytest.fixture(autouse=True)
def no_training(monkeypatch, tmp_path):
    from dio_bench.harness import executors

    def run(self, executor="local", workers=None, address=None):
        if executor not in executors.EXECUTORS:
            raise executors.DioError(f"unknown executor {executor!r}")
        return self

    monkeypatch.setattr(executors.Sweep, "run", run)
    monkeypatch.setattr("dio_bench.bench.bench_engines", lambda *a, **k: "engines")
    monkeypatch.setattr("dio_bench.bench.bench_training", lambda *a, **k: "training")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("DIO_BENCH_RESULTS", str(tmp_path / "r.sqlite"))


@settings(max_examples=int(os.environ.get("DIO_FUZZ_EXAMPLES", 40)), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(COMMANDS), st.sampled_from(SCENARIOS),
       st.lists(st.sampled_from(FLAGS + VALUES), max_size=8))
def test_random_command_lines(capsys, command, scenario, rest):
    argv = [command] + ([scenario] if command == "run" else []) + rest
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse: usage errors and --help/--version
        code = exit_.code
    err = capsys.readouterr().err
    assert "Traceback" not in err, argv
    assert code in (0, 1, 2), (argv, code, err)
    if code == 2:
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1, (argv, err)
