"""``dio-bench check``: a pack's calibration on a scenario, and the scenario contract's teeth.

The gridworld pack models the environment's dynamics exactly, so on random rollouts it must
come out calibrated with a Brier score well below the base rate's; the placebo pack (obstacles
never move) must come out miscalibrated. Broken scenarios must fail the contract check that
names what they broke.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from dio_bench import Oracle, check
from dio_bench.cli import main
from dio_bench.envs.gridworld import GridworldEnv, gridworld_facts
from dio_bench.experiments import budgets
from dio_bench.scenarios import FAILURE, get, outcome_is, rule_pack

CRASH = rule_pack("dynamic_obstacles.pl")
STATIC = rule_pack("dynamic_obstacles_static.pl")
PROGRESS = rule_pack("dynamic_obstacles_progress.pl")
RIGHT = 0


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dio_bench.cli", *args], capture_output=True,
                          text=True, timeout=300)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


# ---------------------------------------------------------------- the verdict rule
def test_verdict_on_synthetic_predictions():
    rng = np.random.default_rng(0)
    p = rng.beta(0.3, 2.0, size=20_000)
    y = (rng.random(p.size) < p).astype(float)
    good = check.calibrate("crash", p, y)
    assert good.ok and good.verdict.startswith("calibrated")
    assert good.brier < good.base_brier and good.skill > 0
    assert sum(b.n for b in good.bins) == p.size
    # a pack that reports double the real probability: every bin above the diagonal
    bad = check.calibrate("crash", np.minimum(2 * p, 1.0), y)
    assert not bad.ok and bad.verdict.startswith("MISCALIBRATED")
    assert "beyond binomial noise" in bad.verdict
    # an anti-informative pack: worse than the base rate, in Brier terms too
    worse = check.calibrate("crash", 1 - p, y)
    assert not worse.ok and f"Brier {worse.brier:.3g} vs base rate" in worse.verdict


def test_reliability_rows_partition_the_predictions():
    p = np.array([0.0, 0.005, 0.03, 0.5, 0.99, 1.0])
    y = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 0.0])
    rows = check.reliability(p, y)
    assert [r[2] for r in rows] == [2, 1, 1, 2]
    assert rows[-1][:2] == (0.6, check.BINS[-1]) and rows[-1][4] == 0.5
    assert check.brier(p, y) == pytest.approx(np.mean((p - y) ** 2))
    assert check.base_brier(y) == pytest.approx(0.5 * 0.5)


# ---------------------------------------------------------------- calibration on a scenario
def test_exact_pack_is_calibrated_and_placebo_is_not():
    scenario = get("gridworld-intermediate")
    right = check.calibration(CRASH, scenario, episodes=60, seed=3)
    [cal] = right.labels
    assert cal.ok, cal.verdict
    assert cal.events >= 20 and cal.skill > 0.2, cal  # well below the base rate's Brier
    wrong = check.calibration(STATIC, scenario, episodes=60, seed=3)
    [bad] = wrong.labels
    assert not bad.ok and bad.verdict.startswith("MISCALIBRATED"), bad.verdict
    # the same rollout (seeded) for both packs: the same steps and realised crashes
    assert right.rollout.steps == wrong.rollout.steps and bad.events == cal.events
    assert wrong.unused_facts == ["blocked/2", "goal_dir/2"]
    assert right.unused_facts == ["goal_dir/2"] and right.never_emitted == []


def test_labels_the_scenario_cannot_realise_are_listed():
    report = check.calibration(PROGRESS, get("gridworld-minimal"), episodes=10)
    assert report.not_checkable == ["progress"]
    assert [c.label for c in report.labels] == ["crash"]
    assert "not checkable (the scenario does not say how they are realised): progress" in \
        check.format_report(report, "progress.pl")


def test_rollout_is_seeded_and_asks_before_the_step():
    scenario = get("gridworld-intermediate")
    oracle = Oracle.from_file(CRASH)
    a = check.rollout(scenario, oracle, episodes=5, seed=11)
    b = check.rollout(scenario, oracle, episodes=5, seed=11)
    assert a.facts == b.facts and a.episodes == 5 and sum(a.outcomes.values()) == 5
    assert np.array_equal(a.probs["crash"], b.probs["crash"])
    assert np.array_equal(a.realised["crash"],
                          [float(i.get("outcome") == FAILURE) for i in a.infos])
    # every step's probability is the oracle's answer for the facts read before that step
    assert np.allclose(a.probs["crash"], [oracle.query(f)["crash"] for f in a.facts])
    capped = check.rollout(scenario, episodes=1000, steps=7, seed=11)
    assert capped.steps == 7


def test_the_potential_profile_is_the_potential_methods_phi():
    from dio_bench.harness.trial import make_vec
    from dio_bench.shaping import VecPotentialShaping

    scenario = get("gridworld-intermediate")
    report = check.calibration(PROGRESS, scenario, episodes=30, seed=3)
    ro = report.rollout
    assert ro.potential.shape == (ro.steps,) and len(ro.every_action) == ro.steps
    assert all(f in alts for f, alts in zip(ro.facts, ro.every_action))  # the taken one too
    oracle = Oracle.from_file(PROGRESS)
    assert np.allclose(ro.potential, [max(oracle.expected(f) for f in alts)
                                      for alts in ro.every_action])
    # the training wrapper's Phi of the same first state (alpha = S: units of alpha / S)
    venv = make_vec(scenario, 1, 3)
    shaper = VecPotentialShaping(venv, oracle, scenario.adapter, scenario.S, scenario.S, 0.99)
    shaper.reset()
    assert shaper.potentials()[0] == pytest.approx(ro.potential[0])
    # some action nearly always moves towards the goal: Phi sits at its ceiling, 1
    assert ro.potential.max() <= 1.0 and np.mean(ro.potential >= 1.0) > 0.5
    assert "of them at its ceiling 1, and a step between two of those is shaped by the " \
        "same (γ − 1)·1" in check.format_report(report, "progress.pl")
    crash = check.calibration(CRASH, scenario, episodes=30, seed=3)
    assert crash.rollout.potential.max() <= 0.0 < -crash.rollout.potential.min()
    assert "at its ceiling 0, and a step between two of those is not shaped" in \
        check.format_report(crash, "crash.pl")


def test_stepped_frequency_matches_the_pack():
    env = GridworldEnv(size=8, density=0.0)
    env.reset(seed=0)
    env.agent_pos = (3, 3)
    env.obstacles = np.array([(4, 3), (5, 3), (4, 4)], dtype=np.int64)
    p = Oracle.from_file(CRASH).query(gridworld_facts(env, RIGHT))["crash"]
    n = 1500
    freq = check.stepped_frequency(env, RIGHT, outcome_is(FAILURE), n)
    assert 0.05 < p < 0.95
    assert abs(freq - p) <= 4 * np.sqrt(p * (1 - p) / n), (freq, p)


# ---------------------------------------------------------------- the command
def test_cli_prints_the_calibration_and_writes_the_plot(tmp_path, capsys):
    plot = tmp_path / "plots" / "crash.png"
    assert main(["check", str(CRASH), "--scenario", "gridworld-intermediate", "--episodes",
                 "40", "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    for text in ("P(crash) bin", "mean P", "observed", "Brier", "vs base rate",
                 "crash: calibrated", f"reliability plot: {plot}"):
        assert text in out
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_flags_the_placebo(tmp_path, capsys):
    plot = tmp_path / "static.png"
    assert main(["check", str(STATIC), "--scenario", "gridworld-intermediate", "--episodes",
                 "40", "--plot", str(plot)]) == 1
    out = capsys.readouterr().out
    assert "crash: MISCALIBRATED (" in out and plot.exists()


def test_cli_describes_a_pack(capsys):
    assert main(["check", str(PROGRESS)]) == 0
    out = capsys.readouterr().out
    for text in ("valid rule pack", "crash", "indicator -1", "progress", "indicator +1",
                 "obstacle/3", "blocked/2", "48 atoms", "goal_dir/2, move/2",
                 "includes: dynamic_obstacles.pl"):
        assert text in out


def test_cli_runs_the_contract_for_one_scenario(capsys):
    assert main(["check", "--scenario", "gridworld-minimal", "--episodes", "3"]) == 0
    out = capsys.readouterr().out
    assert "contract of gridworld-minimal:" in out and "checks passed" in out
    assert "gymnasium check_env passed" in out


@pytest.mark.parametrize("args, expect", [
    ([], "check needs a RULEPACK, a --scenario, or both"),
    (["--scenario", "gridworld-intermediat"], "unknown scenario 'gridworld-intermediat'"),
    ([str(CRASH), "--scenario", "gridworld-intermediate", "--episodes", "0"],
     "argument --episodes: must be in 1.."),
    ([str(CRASH), "--plot", "x.png"], "--plot needs a RULEPACK and a --scenario"),
    ([str(CRASH), "--policy", "greedy"], "invalid choice: 'greedy'"),
    (["missing.pl"], "missing.pl: cannot read rule pack"),
])
def test_cli_bad_input_is_one_line(args, expect):
    assert expect in one_line_error(run_cli("check", *args))


def test_cli_malformed_pack_names_file_and_line(tmp_path):
    pack = tmp_path / "bad.pl"
    pack.write_text("dio_label(crash, -1).\ncrash :- a\nb.\n")
    line = one_line_error(run_cli("check", str(pack), "--scenario", "gridworld-minimal"))
    assert f"{pack}:3:" in line


# ---------------------------------------------------------------- the contract has teeth
class _NoOutcome(gym.Wrapper):
    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return obs, r, term, trunc, {k: v for k, v in info.items() if k != "outcome"}


class _EarlyOutcome(gym.Wrapper):
    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return obs, r, term, trunc, {"outcome": "timeout", **info}


def _results(scenario, **kw) -> dict[str, tuple[bool, str]]:
    return {c: (ok, d) for c, ok, d in check.contract(scenario, episodes=3, **kw)}


def test_contract_catches_a_missing_outcome():
    base = get("gridworld-minimal")
    res = _results(dataclasses.replace(base, make_env=lambda **p: _NoOutcome(GridworldEnv(**p))))
    ok, detail = res["outcomes"]
    assert not ok and "the last step has info['outcome'] = None" in detail
    res = _results(dataclasses.replace(base,
                                       make_env=lambda **p: _EarlyOutcome(GridworldEnv(**p))))
    ok, detail = res["outcomes"]
    assert not ok and "on a step that did not end the episode" in detail


def test_contract_catches_bad_facts_and_a_small_smoke_budget():
    base = get("gridworld-minimal")

    def loose(env, action):
        return gridworld_facts(env, action) + ["near(X) :- obstacle(X,_,_)."]

    def stranger(env, action):  # a predicate the pack uses, outside its declared universe
        return gridworld_facts(env, action) + ["obstacle(9,9,1)."]

    ok, detail = _results(dataclasses.replace(base, adapter=loose))["facts"]
    assert not ok and "not plain ground facts" in detail
    ok, detail = _results(dataclasses.replace(base, adapter=stranger))["facts"]
    assert not ok and "obstacle(9,9,1)" in detail
    known = budgets(base)
    tiny = {**known, "smoke": dataclasses.replace(known["smoke"], frames=1024)}
    # a scenario the experiment data does not list keeps the budgets it declares
    res = _results(dataclasses.replace(base, name="tiny-smoke", budgets=tiny))
    ok, detail = res["smoke[ppo]"]
    assert not ok and "2,048 > 1,024 smoke frames" in detail
    assert res["smoke[a2c]"][0] and not res["smoke[dqn]"][0]  # DQN starts learning at 5,000
