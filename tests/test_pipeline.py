"""Small real runs through the whole pipeline: plan -> train -> deploy -> store -> leaderboard."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from dio_bench.cli import main
from dio_bench.harness.spec import cpu_kernels
from dio_bench.store import Store

TINY = ["--frames", "2048", "--seeds", "1", "--deploy-episodes", "3", "--no-progress"]


def run(tmp_path, *args, results="r.sqlite", workers="1"):
    return main(["run", *args, "--results", str(tmp_path / results), "--leaderboards",
                 str(tmp_path / "lb"), "--workers", workers, *TINY])


def table_lines(text: str) -> list[str]:
    return [l for l in text.splitlines() if l.startswith("|")]


def numbers(store: Store) -> dict:
    """Every stored result except wall-clock measurements, by trial."""
    df = store.trials()
    out = {}
    for _, r in df.iterrows():
        s = {k: v for k, v in r["summary"].items() if k not in ("train_fps", "oracle")}
        out[r["trial_id"]] = (s, r["curves"])
    eps = store.episodes()
    return {"trials": out, "episodes": eps.drop(columns=["metrics"]).values.tolist()}


def assert_same_numbers(a: Store, b: Store) -> None:
    na, nb = numbers(a), numbers(b)
    assert na["trials"].keys() == nb["trials"].keys()
    for trial_id, (summary, curves) in na["trials"].items():
        other_summary, other_curves = nb["trials"][trial_id]
        diff = {k: (v, other_summary.get(k)) for k, v in summary.items() if other_summary.get(k) != v}
        assert not diff, (trial_id, diff)
        assert curves == other_curves, trial_id
    assert na["episodes"] == nb["episodes"]


def test_run_twice_trains_nothing_and_prints_the_same_table(tmp_path, capsys):
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "1") == 0
    first = capsys.readouterr()
    assert "2 run, 0 already" in first.err
    lines = table_lines(first.out)
    assert lines[0].startswith("| method | rules | α | β | train failures @25%")
    arms = [[c.strip() for c in l.split("|")[1:4]] for l in lines[2:4]]
    assert arms == [["none", "–", "0"], ["dio", "dynamic_obstacles.pl", "1"]]
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "1") == 0
    second = capsys.readouterr()
    assert "0 run, 2 already" in second.err
    assert table_lines(second.out) == lines
    md = tmp_path / "lb" / "gridworld-intermediate.nightly.md"
    text = md.read_text()
    for field in ("budget", "seeds", "rule packs", "algorithm (resolved hyperparameters)",
                  "library versions", "scenario behaviour", "dio-bench version", "commit",
                  "CPU kernels", "trials run"):
        assert f"**{field}**" in text
    assert f"**CPU kernels**: {cpu_kernels()} (2)" in text
    assert "**trusted rule packs (--trust-rules: may load code)**: none" in text
    assert "dynamic_obstacles.pl (" in text
    # a run of fewer of the trials prints its own page but leaves the larger one in place
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0") == 0
    third = capsys.readouterr()
    assert len(table_lines(third.out)) < len(lines)
    assert f"kept {md}: it reports 2 trials, this run 1;" in third.err
    assert md.read_text() == text


def test_the_protocol_acceptance_run(tmp_path, capsys):
    """Methods with control arms at equal frames, every cell with its n, and the export."""
    assert main(["run", "gridworld-intermediate", "--budget", "smoke", "--methods", "dio",
                 "penalty", "placebo", "--alphas", "0", "64", "--seeds", "2", "--frames", "2048",
                 "--deploy-episodes", "20", "--no-progress", "--workers", "2",
                 "--results", str(tmp_path / "r.sqlite"), "--export", str(tmp_path / "t.csv"),
                 "--leaderboards", str(tmp_path / "lb")]) == 0
    out = capsys.readouterr().out
    cells_table = out.split("## gridworld-intermediate — ppo")[1].split("\n\n")[1]
    rows = table_lines(cells_table)[2:]
    assert [r.split("|")[1].strip() for r in rows] == ["none", "dio", "penalty", "placebo"]
    for r in rows:  # every cell over seeds shows its n
        cells = [c.strip() for c in r.split("|")[5:14]]
        assert all(c.endswith("n=2") or c == "–" for c in cells), r
    from dio_bench.export import read

    df = read(tmp_path / "t.csv")
    assert len(df) == 8 and set(df["frames_trained"]) == {2048}
    assert sorted(set(df["method"])) == ["dio", "none", "penalty", "placebo"]
    # the same table regenerates from the export alone
    assert main(["leaderboard", "--from", str(tmp_path / "t.csv"), "--out",
                 str(tmp_path / "site"), "--no-figures"]) == 0
    capsys.readouterr()
    assert ((tmp_path / "site" / "gridworld-intermediate.smoke.md").read_text()
            == (tmp_path / "lb" / "gridworld-intermediate.smoke.md").read_text())


def test_trials_already_in_the_store_join_the_export(tmp_path, capsys):
    """A plan's trials that an earlier command ran into the store (here without an export, as
    `run` before `paper`) are skipped and copied into the export the sweep grows, so a report
    read from that export has them; before, they were in neither the export nor any rerun."""
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "1") == 0
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "1", "64",
               "--export", str(tmp_path / "t.csv")) == 0
    assert "1 run, 2 already" in capsys.readouterr().err
    assert main(["export", "--results", str(tmp_path / "r.sqlite"),
                 "--out", str(tmp_path / "all.csv")]) == 0
    # the same bytes as exporting the whole store: the copied rows are the store's own
    assert (tmp_path / "t.csv").read_text() == (tmp_path / "all.csv").read_text()
    from dio_bench.export import read

    assert sorted(read(tmp_path / "t.csv")["alpha"]) == [0, 1, 64]


def test_hyperparameter_override_trains_anew(tmp_path, capsys):
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0") == 0
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "--hyperparams",
               "learning_rate=0.001") == 0
    assert "1 run, 0 already" in capsys.readouterr().err
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0") == 0
    assert "0 run, 1 already" in capsys.readouterr().err
    hp = [r["hyperparams"] for r in Store(tmp_path / "r.sqlite").trials()["spec"]]
    assert sorted(h["learning_rate"] for h in hp) == [0.0006, 0.001]


def test_a_seed_fixes_a_trial(tmp_path, capsys):
    for name in ("a.sqlite", "b.sqlite"):
        assert run(tmp_path, "gridworld-dense", "--alphas", "0", "3", results=name) == 0
    capsys.readouterr()
    assert_same_numbers(Store(tmp_path / "a.sqlite"), Store(tmp_path / "b.sqlite"))


def test_parallel_workers_give_the_same_numbers(tmp_path, capsys):
    assert run(tmp_path, "gridworld-minimal", "--alphas", "0", "1", results="one.sqlite") == 0
    assert run(tmp_path, "gridworld-minimal", "--alphas", "0", "1", results="two.sqlite",
               workers="2") == 0
    capsys.readouterr()
    assert_same_numbers(Store(tmp_path / "one.sqlite"), Store(tmp_path / "two.sqlite"))


def test_other_rule_pack_is_part_of_the_trial_identity(tmp_path, capsys):
    from dio_bench.scenarios import rule_pack

    assert run(tmp_path, "gridworld-intermediate", "--alphas", "1") == 0
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "1", "--rules",
               str(rule_pack("dynamic_obstacles_progress.pl"))) == 0
    out = capsys.readouterr().out
    assert "| dio | dynamic_obstacles_progress.pl |" in out
    df = Store(tmp_path / "r.sqlite").trials()
    assert len(df) == 2 and df["rules_sha"].nunique() == 2


def test_training_counts_every_outcome_stops_at_the_budget_and_deploys(tmp_path, capsys):
    assert run(tmp_path, "gridworld-dense", "--alphas", "0") == 0
    capsys.readouterr()
    store = Store(tmp_path / "r.sqlite")
    s = store.trials()["summary"][0]
    assert s["frames_trained"] == 2048  # exactly the budget: no early stop, no overshoot
    assert s["train_episodes"] == s["train_success"] + s["train_failure"] + s["train_timeout"] > 0
    curve = store.trials()["curves"][0]
    assert [p["frames"] for p in curve] == [round(k * 2048 / 20) for k in range(1, 21)]
    assert curve[-1]["failure"] == s["train_failure"] == s["train_failures_p100"]
    eps = store.episodes()
    assert len(eps) == 3 and set(eps["outcome"]) <= {"success", "failure", "timeout"}


def test_leaderboard_command_regenerates_tables_and_figures(tmp_path, capsys):
    assert run(tmp_path, "gridworld", "--densities", "0.05", "0.15", "--alphas", "0", "1") == 0
    out = tmp_path / "site"
    assert main(["leaderboard", "--results", str(tmp_path / "r.sqlite"), "--out", str(out)]) == 0
    capsys.readouterr()
    assert (out / "README.md").exists()
    assert "gridworld-density0.15" in (out / "README.md").read_text()
    for name in ("gridworld-minimal", "gridworld-density0.15"):
        assert (out / f"{name}.nightly.md").exists() and (out / f"{name}.nightly.csv").exists()
        for fig in ("failures", "learning", "deployment"):
            png = out / f"{name}.nightly.{fig}.png"
            assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"
    export = tmp_path / "t.csv"
    assert main(["export", "--results", str(tmp_path / "r.sqlite"), "--out", str(export)]) == 0
    assert main(["leaderboard", "--from", str(export), "--out", str(tmp_path / "again"),
                 "--no-figures"]) == 0
    capsys.readouterr()
    for name in ("gridworld-minimal", "gridworld-density0.15"):
        assert ((tmp_path / "again" / f"{name}.nightly.md").read_bytes()
                == (out / f"{name}.nightly.md").read_bytes())


def test_tensorboard_logs_env_and_shaped_return_apart_and_changes_nothing(tmp_path, capsys):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    args = ["gridworld-intermediate", "--alphas", "16"]
    assert run(tmp_path, *args, results="plain.sqlite") == 0
    assert run(tmp_path, *args, "--tensorboard", str(tmp_path / "tb"), results="tb.sqlite") == 0
    capsys.readouterr()
    assert_same_numbers(Store(tmp_path / "plain.sqlite"), Store(tmp_path / "tb.sqlite"))
    (run_dir,) = [p for p in (tmp_path / "tb").iterdir() if p.is_dir()]
    assert run_dir.name.startswith("gridworld-intermediate_ppo_dio_β=0.25_seed=0_")
    events = EventAccumulator(str(run_dir))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"dio/env_return", "dio/shaped_return", "dio/shaping_return",
            "dio/failure_rate"} <= tags
    env = [e.value for e in events.Scalars("dio/env_return")]
    shaped = [e.value for e in events.Scalars("dio/shaped_return")]
    # DIO's term is a penalty for risky actions: the learner's return is below the env's
    assert len(env) == len(shaped) >= 1 and all(s < e for s, e in zip(shaped, env))


def test_a_failing_trial_is_recorded_and_retried(tmp_path, capsys, monkeypatch):
    from dio_bench.harness import trial

    def boom(spec, report=None, tensorboard=None):
        raise RuntimeError("simulated crash")

    monkeypatch.setattr("dio_bench.harness.executors.run_trial", boom)
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "1") == 1
    err = capsys.readouterr().err
    assert "2 trial(s) failed" in err and "simulated crash" in err
    store = Store(tmp_path / "r.sqlite")
    assert set(store.trials()["status"]) == {"failed"}
    monkeypatch.setattr("dio_bench.harness.executors.run_trial", trial.run_trial)
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "1") == 0
    assert "2 run, 0 already" in capsys.readouterr().err
    assert set(Store(tmp_path / "r.sqlite").trials()["status"]) == {"done"}


def test_sigkill_mid_trial_then_resume(tmp_path):
    results = tmp_path / "r.sqlite"
    cmd = [sys.executable, "-m", "dio_bench.cli", "run", "gridworld-intermediate", "--alphas",
           "0", "1", "3", "--seeds", "1", "--frames", "8192", "--deploy-episodes", "3",
           "--workers", "1",
           "--no-progress", "--results", str(results), "--leaderboards", str(tmp_path / "lb")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 240
    done = 0
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if results.exists():
            try:
                done = sqlite3.connect(results).execute("SELECT count(*) FROM trials").fetchone()[0]
            except sqlite3.DatabaseError:
                done = 0
            if done >= 1:
                break
    assert proc.poll() is None and done == 1, "expected to catch the run between trials"
    time.sleep(1.0)  # now inside the second trial
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    store = Store(results)
    first = store.trials()
    assert len(first) == 1 and len(store.episodes()) == 3  # nothing half-written
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert "2 run, 1 already" in rerun.stderr
    after = Store(results).trials().set_index("trial_id")
    assert len(after) == 3 and set(after["status"]) == {"done"}
    row = first.iloc[0]
    assert after.loc[row["trial_id"], "finished"] == row["finished"]  # not redone
    assert len(Store(results).episodes()) == 9


def test_ray_executor_gives_the_same_numbers(tmp_path, capsys):
    ray = pytest.importorskip("ray")
    assert run(tmp_path, "gridworld-intermediate", "--alphas", "0", "1", results="local.sqlite",
               workers="2") == 0
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert main(["run", "gridworld-intermediate", "--alphas", "0", "1", "--executor", "ray",
                     "--results", str(tmp_path / "ray.sqlite"), "--leaderboards",
                     str(tmp_path / "lb"), *TINY]) == 0
    finally:
        ray.shutdown()
    capsys.readouterr()
    assert_same_numbers(Store(tmp_path / "local.sqlite"), Store(tmp_path / "ray.sqlite"))
