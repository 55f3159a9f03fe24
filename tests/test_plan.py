"""Planning a sweep: weights (alpha and beta), methods, algorithms, paired seeds, identity."""

from __future__ import annotations

import pytest

from dio_bench import DioError, ScenarioError
from dio_bench.experiments import PAPER_ALPHAS, budgets, plan
from dio_bench.scenarios import get


def test_the_budget_weight_axis_is_in_beta():
    specs = plan("gridworld-intermediate", budget="full")
    betas = budgets(get("gridworld-intermediate"))["full"].betas
    assert max(betas) >= 10
    assert sorted({s.beta for s in specs}) == sorted(betas)
    assert {s.alpha for s in specs if s.beta == 10} == {640.0}  # S = 64 on 8x8
    assert {s.seed for s in specs} == set(range(20))
    assert len({s.trial_id for s in specs}) == len(specs)
    assert [s.trial_id for s in specs] == [s.trial_id for s in plan("gridworld-intermediate",
                                                                    budget="full")]


def test_weight_zero_is_the_none_arm_planned_once():
    specs = plan("gridworld-intermediate", alphas=[0, 64], methods=["dio", "penalty", "placebo"],
                 seeds=2, budget="smoke")
    arms = sorted({(s.method, s.alpha) for s in specs})
    assert arms == [("dio", 64.0), ("none", 0.0), ("penalty", 64.0), ("placebo", 64.0)]
    assert len(specs) == 8
    none = [s for s in specs if s.method == "none"]
    assert all(s.rules is None and s.rules_sha == "" for s in none)
    placebo = {s.rules_sha for s in specs if s.method == "placebo"}
    assert placebo and placebo != {s.rules_sha for s in specs if s.method == "dio"}


def test_paper_alphas_and_explicit_alphas():
    specs = plan("gridworld-minimal", alphas=PAPER_ALPHAS, seeds=1)
    assert sorted(s.alpha for s in specs) == list(PAPER_ALPHAS)


def test_algorithms_are_an_axis_with_their_own_settings():
    specs = plan("gridworld-intermediate", alphas=[0], algos=["ppo", "a2c", "dqn"], seeds=1)
    assert [s.algo for s in specs] == ["ppo", "a2c", "dqn"]
    assert len({s.trial_id for s in specs}) == 3
    assert specs[0].hyperparams["n_steps"] != specs[1].hyperparams["n_steps"]


def test_hyperparameter_overrides_change_the_identity():
    base = plan("gridworld-intermediate", alphas=[0], seeds=1)[0]
    lr = plan("gridworld-intermediate", alphas=[0], seeds=1,
              hyperparams={"learning_rate": 0.001})[0]
    assert lr.hyperparams["learning_rate"] == 0.001 and lr.trial_id != base.trial_id
    with pytest.raises(DioError, match="no hyperparameter 'learning_rat'"):
        plan("gridworld-intermediate", alphas=[0], seeds=1, hyperparams={"learning_rat": 1})


def test_identity_covers_versions_and_protocol(monkeypatch):
    from dataclasses import replace

    import dio_bench.identity as identity

    base = plan("gridworld-intermediate", alphas=[1], seeds=1)[0]
    before = base.trial_id
    assert replace(base, env_version=2).trial_id != before
    assert replace(base, method_version=2).trial_id != before
    assert replace(base, reads="x").trial_id != before
    assert replace(base, versions={**base.versions, "torch": "0"}).trial_id != before
    assert replace(base, engine="reference").trial_id == before  # same answers, same trial
    monkeypatch.setattr(identity, "PROTOCOL", identity.PROTOCOL + 1)
    assert base.trial_id != before


def test_planning_is_not_identity():
    """The budget's name, a seed count, the weights planned beside it and the rule pack's path
    shape nothing a trial measures: none of them moves its id."""
    from dataclasses import replace

    full = plan("gridworld-intermediate", budget="full", methods=["dio"])
    more = plan("gridworld-intermediate", budget="full", methods=["dio"], seeds=25)
    assert {s.trial_id for s in full} < {s.trial_id for s in more}
    one = plan("gridworld-intermediate", betas=[1], seeds=1, budget="full")[-1]
    assert one.trial_id in {s.trial_id for s in full}
    assert replace(one, budget="mine", rules="/elsewhere/p.pl").trial_id == one.trial_id


def test_the_id_is_the_hash_of_the_identity_record():
    from dataclasses import asdict

    from dio_bench.identity import identity_of, trial_id_of

    s = plan("gridworld-intermediate", alphas=[1], seeds=1)[-1]
    record = s.identity()
    assert trial_id_of(record) == s.trial_id
    assert record["env"] == {"family": "gridworld", "version": 1,
                             "params": {"size": 8, "density": 0.1}}
    assert {"problog", "PySDD", "sb3-contrib", "minigrid", "torch"} <= set(record["libraries"])
    assert identity_of(asdict(s)) == record  # what a store keeps rebuilds the same record


def test_penalty_reads_only_the_labels(tmp_path):
    """A pack whose world rules differ but whose labels are the same is the same penalty trial,
    and another dio trial."""
    from dio_bench.scenarios import rule_pack

    edited = tmp_path / "edited.pl"
    edited.write_text(rule_pack("dynamic_obstacles.pl").read_text() + "\n% an edit\n")
    kw = dict(alphas=[1], seeds=1, methods=["dio", "penalty"])
    base = {s.method: s.trial_id for s in plan("gridworld-intermediate", **kw)}
    other = {s.method: s.trial_id for s in plan("gridworld-intermediate", rules=edited, **kw)}
    assert other["penalty"] == base["penalty"] and other["dio"] != base["dio"]


def test_family_with_densities_reuses_registered_scenarios():
    specs = plan("gridworld", alphas=[0], seeds=1, densities=[0.05, 0.1, 0.15])
    assert [s.scenario for s in specs] == ["gridworld-minimal", "gridworld-intermediate",
                                           "gridworld-minimal"]
    assert [s.params["density"] for s in specs] == [0.05, 0.1, 0.15]
    assert specs[1].trial_id == plan("gridworld-intermediate", alphas=[0], seeds=1)[0].trial_id


def test_densities_are_checked_by_the_scenarios_own_range():
    assert plan("highway", alphas=[0], seeds=1, densities=[1.5])[0].params["density"] == 1.5
    with pytest.raises(DioError, match=r"outside gridworld's range \[0, 0.9\]"):
        plan("gridworld", alphas=[0], densities=[1.5])


def test_the_rule_pack_hash_is_part_of_the_identity(tmp_path):
    from dio_bench.scenarios import rule_pack

    copy = tmp_path / "copy.pl"
    copy.write_text(rule_pack("dynamic_obstacles.pl").read_text())
    edited = tmp_path / "edited.pl"
    edited.write_text(copy.read_text() + "\n% edited\n")
    base = plan("gridworld-intermediate", alphas=[1], seeds=1)[0].trial_id
    assert plan("gridworld-intermediate", alphas=[1], seeds=1, rules=copy)[0].trial_id == base
    assert plan("gridworld-intermediate", alphas=[1], seeds=1, rules=edited)[0].trial_id != base


@pytest.mark.parametrize("kwargs, match", [
    ({"alphas": [-0.5]}, "weights must be >= 0"), ({"budget": "huge"}, "unknown budget"),
    ({"seeds": 0}, "--seeds"), ({"methods": ["magic"]}, "unknown method 'magic'"),
    ({"algos": ["sac"]}, "unknown algorithm 'sac'"),
    ({"alphas": [1], "betas": [1]}, "not both"),
])
def test_bad_plans(kwargs, match):
    with pytest.raises(DioError, match=match):
        plan("gridworld-intermediate", **kwargs)


def test_unknown_name_suggests():
    with pytest.raises(ScenarioError, match="did you mean gridworld-dense"):
        plan("gridworld-dens")


def test_an_installed_copy_names_the_commit_its_installer_declared(monkeypatch):
    import subprocess as sp

    from dio_bench.harness import executors

    untracked = lambda *a, **k: sp.CompletedProcess(a, 1, "", "")  # noqa: E731 - not a checkout
    monkeypatch.setattr(executors.subprocess, "run", untracked)
    monkeypatch.delenv("DIO_BENCH_COMMIT", raising=False)
    assert executors.code_version() is None
    monkeypatch.setenv("DIO_BENCH_COMMIT", "abc123def456")
    assert executors.code_version() == "abc123def456"


def test_the_code_is_dirty_when_code_changes_not_when_a_run_writes_its_tables(tmp_path):
    import subprocess as sp

    from dio_bench.harness import executors

    def git(*args):
        sp.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=tmp_path,
               check=True, capture_output=True)

    pkg = tmp_path / "dio_bench" / "harness"
    pkg.mkdir(parents=True)
    (pkg / "executors.py").write_text("code\n")
    (tmp_path / "leaderboards").mkdir()
    (tmp_path / "leaderboards" / "page.md").write_text("table\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "c")
    clean = executors.code_version(pkg)
    assert clean and not clean.endswith("-dirty")
    (tmp_path / "leaderboards" / "page.md").write_text("another table\n")  # what `run` writes
    (tmp_path / "notes.txt").write_text("untracked\n")
    assert executors.code_version(pkg) == clean
    (pkg / "executors.py").write_text("other code\n")
    assert executors.code_version(pkg) == f"{clean}-dirty"
