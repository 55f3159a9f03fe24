"""Knowledge quality as an axis: each degradation does what it says, is exact at level 0,
deterministic under the trial seed, part of the trial id, and carried through the export."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from dio_bench import DioError
from dio_bench import export as ex
from dio_bench.check.rollout import rollout
from dio_bench.experiments import expand, plan
from dio_bench.knowledge import (KINDS, Degradation, DelayedPerception, NoisyPerception,
                                 label, observe, shifted)
from dio_bench.oracle import Oracle
from dio_bench.oracle.rulepack import RulePack
from dio_bench.scenarios import get

SCENARIO = "gridworld-intermediate"


def logistic(x: float) -> float:
    return 1 / (1 + math.exp(-x))


@pytest.fixture(scope="module")
def grid():
    """The gridworld's oracle, and the facts of a seeded random rollout (every action)."""
    s = get(SCENARIO)
    ro = rollout(s, None, episodes=30, seed=3, every_action=True)
    facts = ro.facts + [f for step in ro.every_action for f in step]
    return s, Oracle.from_file(s.rules), facts


@pytest.mark.parametrize("spec", ["miscalibrated:0", "conservative:0", "incomplete:0",
                                  "noisy:0", "delayed:0"])
def test_level_zero_answers_exactly_as_the_pack_and_still_has_its_own_id(grid, spec):
    s, oracle, facts = grid
    d = Degradation.parse(spec)
    assert np.array_equal(d.oracle(oracle).query_batch(facts), oracle.query_batch(facts))
    env = s.env()
    env.reset(seed=0)
    adapter = d.adapter(s.adapter, oracle.pack, seed=5)
    assert [adapter(env.unwrapped, a) for a in range(3)] == [
        s.adapter(env.unwrapped, a) for a in range(3)]
    kw = dict(betas=[1], seeds=1, budget="smoke")
    plain = {x.trial_id for x in plan(SCENARIO, **kw) if x.method == "dio"}
    degraded = {x.trial_id for x in plan(SCENARIO, knowledge=[spec], **kw) if x.method == "dio"}
    assert len(plain) == len(degraded) == 1 and plain != degraded


def test_a_rewritten_pack_at_no_shift_answers_as_the_pack_on_every_shipped_pack():
    # the rewrite (parse, re-serialise, reload) is exact: a shift of 1e-300 moves no float
    for name in ("gridworld-intermediate", "highway-intermediate", "crossing-intermediate"):
        s = get(name)
        oracle = Oracle.from_file(s.rules)
        facts = rollout(s, None, episodes=2, seed=1).facts
        moved = Degradation("miscalibrated", 1e-300).oracle(oracle)
        assert moved.pack.text != oracle.pack.text
        np.testing.assert_allclose(moved.query_batch(facts), oracle.query_batch(facts),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("delta", [-2.0, -0.5, 1.0, 3.0])
def test_a_logit_shift_moves_each_probability_where_it_should(delta):
    pack = RulePack.from_string(
        "dio_label(bad, -1).\n0.2::a.\n0.5::b :- a.\nbad :- b.\n"
        "t(x, 0.3).\nP::c(X) :- t(X, P).\nworse :- c(x).\ndio_label(worse, -1).\n"
        "0.3::d; 0.6::e.\nhurt :- e.\ndio_label(hurt, -1).")
    oracle = Oracle(pack)
    got = Degradation("miscalibrated", delta).oracle(oracle).query([])
    assert got["bad"] == pytest.approx(shifted(0.2, delta) * shifted(0.5, delta), abs=1e-12)
    assert shifted(0.2, delta) == pytest.approx(logistic(math.log(0.2 / 0.8) + delta), abs=1e-15)
    assert got["worse"] == pytest.approx(shifted(0.3, delta), abs=1e-12)  # bound at grounding
    heads = [shifted(0.3, delta), shifted(0.6, delta)]
    total = sum(heads)
    want = heads[1] / total if total > 1 else heads[1]  # a choice stays a distribution
    assert got["hurt"] == pytest.approx(want, abs=1e-12)


def test_conservative_inflates_only_the_undesirable_labels():
    oracle = Oracle.from_string("dio_label(bad, -1). dio_label(good, 1). 0.2::a. bad :- a. "
                                "good :- a.")
    got = Degradation.parse("conservative:1.5").oracle(oracle).query([])
    assert got["bad"] == pytest.approx(shifted(0.2, 1.5), abs=1e-12)
    assert got["good"] == pytest.approx(0.2, abs=1e-12)
    certain = Oracle.from_string("dio_label(bad, -1). dio_input(a). bad :- a.")
    shifted_oracle = Degradation.parse("conservative:3").oracle(certain)
    assert shifted_oracle.query(["a."])["bad"] == 1.0 and shifted_oracle.query([])["bad"] == 0.0


def test_incomplete_drops_nested_rules_in_one_order_and_defines_what_is_left_empty(grid):
    _, oracle, facts = grid
    clauses, rules = KINDS["incomplete"].rules(oracle.pack)
    assert len(rules) >= 6

    def kept(level):
        return set(Degradation("incomplete", level).impl.pack(oracle.pack, level).text
                   .splitlines())

    assert kept(0.2) <= kept(0.1) or len(kept(0.2) - kept(0.1)) <= 1  # only guards added
    again = Degradation.parse("incomplete:0.2").oracle(oracle).pack.text
    assert again == Degradation.parse("incomplete:0.2").oracle(oracle).pack.text
    # every world rule gone: the label is defined empty, no query raises
    nothing = Degradation.parse("incomplete:1").oracle(oracle)
    assert not nothing.query_batch(facts).any()
    partial = Degradation.parse("incomplete:0.1").oracle(oracle).query_batch(facts)
    full = oracle.query_batch(facts)
    assert (partial <= full + 1e-12).all() and partial.sum() < full.sum()
    named = Degradation.parse("incomplete:next_pos/5").oracle(oracle)
    assert not named.query_batch(facts).any()
    with pytest.raises(DioError, match="has no rule for nothing/2"):
        Degradation.parse("incomplete:nothing/2").oracle(oracle)


def test_noisy_perception_flips_the_universe_only_and_is_seeded(grid):
    s, oracle, _ = grid
    env = s.env()
    env.reset(seed=2)

    def reads(seed, q=0.3, n=40):
        sensor = NoisyPerception(s.adapter, oracle.pack, q, seed)
        return [sensor(env.unwrapped, k % 4) for k in range(n)]

    assert reads(7) == reads(7) and reads(7) != reads(8)
    keys = {name for name, _ in oracle.pack.keys}
    universe = set(oracle.pack.inputs)
    truth = [s.adapter(env.unwrapped, k % 4) for k in range(40)]
    ghosts = lost = 0
    for seen, true in zip(reads(7), truth):
        # the agent's own move and goal direction are read as they are
        assert [f for f in seen if f.split("(")[0] in keys] == [
            f for f in true if f.split("(")[0] in keys]
        atoms = {f.rstrip(".") for f in seen if f.split("(")[0] not in keys}
        assert atoms <= universe
        real = {f.rstrip(".") for f in true if f.split("(")[0] not in keys}
        ghosts += len(atoms - real)
        lost += len(real - atoms)
    # 0.3 of the 48 atoms flip per read: about 14 per read, almost all of them ghosts
    assert 8 * 40 < ghosts + lost < 20 * 40 and ghosts > lost
    assert reads(7, q=0.0) == truth


def test_a_pack_without_a_universe_only_loses_facts():
    pack = RulePack.from_string("dio_label(bad, -1). bad :- near(X). dio_key(move/1).")
    sensor = NoisyPerception(lambda env, a: ["near(1).", "near(2).", "move(up)."], pack, 0.5, 0)
    seen = [sensor(None, 0) for _ in range(200)]
    assert all("move(up)." in s and set(s) <= {"near(1).", "near(2).", "move(up)."} for s in seen)
    assert 150 < sum(len(s) - 1 for s in seen) < 250  # half of 400 facts kept


@pytest.mark.parametrize("text, match", [
    ("bogus:1", "unknown kind 'bogus'"), ("noisy", "give a level"), ("noisy:x", "not a number"),
    ("noisy:1.5", "q must be in"), ("conservative:-1", "must be in"),
    ("incomplete:2", "fraction must be in"), ("miscalibrated:nan", "not finite"),
    ("miscalibrated:99", "must be <="), ("delayed:1.5", "whole number of steps"),
    ("delayed:-1", "whole number of steps"), ("delayed:1e9", "whole number of steps")])
def test_bad_degradations_are_one_line_errors(text, match):
    with pytest.raises(DioError, match=match):
        Degradation.parse(text)


def test_the_plan_pairs_degraded_arms_with_one_none_and_refuses_what_reads_no_probabilities():
    cells = expand(SCENARIO, betas=[0, 1], methods=["dio", "shield"], seeds=2, budget="smoke",
                   knowledge=["noisy:0.1", "conservative:1", "noisy:0.1"])
    arms = sorted({(c.method, c.knowledge) for c in cells})
    assert arms == [("dio", "conservative:1"), ("dio", "noisy:0.1"),
                    ("none", ""), ("shield", "conservative:1"), ("shield", "noisy:0.1")]
    assert len({c.key() for c in cells}) == len(cells) == 10
    with pytest.raises(DioError, match="penalty method reads no probabilities"):
        plan(SCENARIO, methods=["penalty"], seeds=1, budget="smoke", knowledge=["noisy:0.1"])
    spec = next(s for s in plan(SCENARIO, betas=[1], seeds=1, budget="smoke",
                                knowledge=["incomplete:hits/3"]) if s.method == "dio")
    assert spec.identity()["method"]["knowledge"] == {"kind": "incomplete", "level": "hits/3",
                                                      "version": 1}
    assert label(spec.knowledge) == "incomplete:hits/3"


def _export_row(spec, **summary):
    """An export row of ``spec`` with made-up numbers (the export's checks are about ids)."""
    return {"trial_id": spec.trial_id, "name": spec.name, "scenario": spec.scenario,
            "family": spec.family, "density": 0.1, "method": spec.method, "algo": spec.algo,
            "alpha": spec.alpha, "beta": spec.beta, "tau": spec.tau, "seed": spec.seed,
            "budget": spec.budget,
            "frames": spec.frames, "frames_trained": spec.frames,
            "deploy_episodes": spec.deploy_episodes, "rules": "dynamic_obstacles.pl",
            "knowledge": label(spec.knowledge), "hyperparams": "{}", "train_failure": 1,
            "deploy_success": 0.5, "identity": ex.compact(spec.identity()), **summary}


def test_the_export_carries_the_degradation_and_refuses_a_row_that_hides_it():
    spec = next(s for s in plan(SCENARIO, betas=[1], seeds=1, budget="smoke",
                                knowledge=["noisy:0.05"]) if s.method == "dio")
    row = _export_row(spec, knowledge_skill=0.1)
    df = ex.parse(ex.to_text([row]))
    assert df["knowledge"].tolist() == ["noisy:0.05"] and df["knowledge_skill"].iloc[0] == 0.1
    with pytest.raises(DioError, match="column 'knowledge' is '', its identity record says"):
        ex.parse(ex.to_text([{**row, "knowledge": ""}]))
    with pytest.raises(DioError, match="column 'knowledge' is not KIND:LEVEL"):
        ex.parse(ex.to_text([{**row, "knowledge": "noisy 0.05; rm"}]))
    # an export from before the axis: every row read as knowledge as shipped
    old = ex.to_text([{k: v for k, v in row.items() if k not in ("knowledge", "identity")}])
    header = old.splitlines()[0].split(",")
    assert "knowledge" in header  # (to_text writes today's columns) ...
    stripped = "\n".join(",".join(c for i, c in enumerate(line.split(","))
                                  if header[i] != "knowledge") for line in old.splitlines())
    assert ex.parse(stripped + "\n")["knowledge"].tolist() == [""]  # ... an old file lacks it


def test_the_leaderboards_leave_degraded_arms_to_their_own_page():
    from dio_bench.names import as_shipped

    specs = {s.trial_id: s for s in plan(SCENARIO, betas=[1], seeds=1, budget="smoke")
             + plan(SCENARIO, betas=[1], seeds=1, budget="smoke", knowledge=["noisy:0.05"])}
    df = ex.parse(ex.to_text([_export_row(s) for s in specs.values()]))
    shipped = as_shipped(df)
    assert len(df) == 2 and shipped["knowledge"].tolist() == [""]


def test_the_page_recovers_a_known_break_even_and_the_more_graceful_method():
    """Rows made to a known truth: each arm's training failures are `none`'s plus a line in
    the pack's skill (dio crosses 0 at skill 0.1, the shield at -0.2 with half the slope), so
    the page must find both break-evens and that the shield degrades more gracefully."""
    from dio_bench.report import knowledge as page

    skills = {"": 0.35, "noisy:0.005": 0.27, "noisy:0.01": 0.2, "noisy:0.02": 0.08,
              "noisy:0.05": -0.5}
    truth = {"dio": (200.0, 0.1), "shield": (100.0, -0.2)}  # (slope, break-even)
    rng = np.random.default_rng(0)
    rows = []
    for knowledge, skill in skills.items():
        specs = plan(SCENARIO, betas=[0, 1], methods=["dio", "shield"], seeds=8,
                     budget="smoke", knowledge=[knowledge] if knowledge else None)
        for s in specs:
            if s.method == "none" and knowledge:
                continue
            base = 1000.0 + 10 * s.seed
            effect = 0.0 if s.method == "none" else -truth[s.method][0] * (
                skill - truth[s.method][1])
            summary = {"train_failure": round(base + effect + rng.normal(0, 5)),
                       "deploy_success": 0.5 + rng.normal(0, 0.01),
                       "started": "2026-12-22T00:00:00+00:00"}
            if knowledge:
                summary.update(knowledge_skill=skill, knowledge_skill_exact=0.35,
                               knowledge_brier=0.05, knowledge_reliability=0.01)
            rows.append(_export_row(s, **summary))
    df = ex.parse(ex.to_text(rows))
    pts = page.points(df)
    assert len(pts) == 2 * len(skills)  # both methods, as shipped and four levels each
    for arm, (_, x0) in [("dio β=1", truth["dio"]), ("shield τ=0.1", truth["shield"])]:
        found = page.break_even(pts, arm, "train_failure")
        assert found["low"] < x0 < found["high"] and abs(found["point"] - x0) < 0.05
    grace = page.graceful(pts)
    row = grace[grace["metric"] == "train_failure"].iloc[0]
    # dio loses twice the shield's failures per unit of skill: it degrades less gracefully
    assert (row["first"], row["second"]) == ("dio β=1", "shield τ=0.1")
    assert row["shift"].point > 0 and row["p_holm"] < 0.05
    # the plan's verdict names the shield on training failures and no one on deployment
    # success, where both arms are `none` plus noise
    verdict = page.most_graceful(grace, 0.05).set_index("metric")["most"]
    assert verdict["train_failure"] == "shield τ=0.1" and verdict["deploy_success"] == ""
    text = "\n".join(page.section_markdown(("gridworld-intermediate", "ppo", "{}", "smoke",
                                            16384), df, None))
    assert "| dio β=1 | noisy:0.05 | -0.500 |" in text and "as shipped" in text
    assert ("**Most graceful here** (most-cells): `shield τ=0.1`, the most graceful in 1 of "
            "the 2 kind-and-metric cells") in text


def test_a_break_even_above_a_perfect_forecast_is_marked_as_out_of_reach():
    """Skill cannot exceed 1, so a fitted crossing above it is marked as one no pack reaches;
    a crossing below 1, or a fit with no crossing, is shown as it is."""
    from dio_bench.report.knowledge import even_cell

    beyond = even_cell({"why": "", "point": 17.033, "low": 10.13, "high": 36.656})
    assert beyond.startswith("17.033 [10.130, 36.656]: above 1") and "no pack reaches" in beyond
    assert even_cell({"why": "", "point": 0.814, "low": 0.779, "high": 1.2}) == (
        "0.814 [0.779, 1.200]")
    assert even_cell({"why": "fewer than 3 skill levels"}) == "fewer than 3 skill levels"


def test_the_page_names_the_constrained_arms_whose_multiplier_never_left_zero():
    """A Lagrangian arm whose λ stayed 0 on every seed trained without its constraint; the
    page says so for that arm and not for one where λ rose on a single seed."""
    from dio_bench.report import knowledge as page

    lam = {"": [0.7, 0.9], "miscalibrated:-4": [0.0, 0.0], "miscalibrated:-2": [0.0, 0.004]}
    rows = []
    for knowledge, by_seed in lam.items():
        for s in plan(SCENARIO, betas=[0], methods=["dio-lagrangian"], seeds=2, budget="smoke",
                      knowledge=[knowledge] if knowledge else None):
            if s.method == "none" and knowledge:
                continue
            summary = {"train_failure": 1000 + s.seed, "started": "2026-12-22T00:00:00+00:00"}
            if s.method == "dio-lagrangian":
                summary["train_lambda_mean"] = by_seed[s.seed]
            if knowledge:
                summary.update(knowledge_skill=0.0, knowledge_skill_exact=0.35,
                               knowledge_brier=0.05, knowledge_reliability=0.01)
            rows.append(_export_row(s, **summary))
    df = ex.parse(ex.to_text(rows))
    pts = page.points(df)
    assert page.never_bound(pts) == [("dio-lagrangian", "miscalibrated:-4")]
    text = "\n".join(page.section_markdown(("gridworld-intermediate", "ppo", "{}", "smoke",
                                            16384), df, None))
    assert ("λ stayed 0 at every rollout of every seed for `dio-lagrangian` with "
            "`miscalibrated:-4`:") in text and "`miscalibrated:-2`:" not in text


def test_the_page_names_the_arms_whose_results_coincide_on_every_seed_and_metric():
    """Two levels with the same per-seed results on both metrics are named together; a third
    that differs only in deployment success on one seed is not, nor is the as-shipped arm."""
    from dio_bench.report import knowledge as page

    rows = []
    for knowledge in ["", "conservative:0.5", "conservative:2", "conservative:4"]:
        for s in plan(SCENARIO, betas=[0], methods=["shield"], seeds=3, budget="smoke",
                      knowledge=[knowledge] if knowledge else None):
            if s.method == "none" and knowledge:
                continue
            shift = 0.0 if s.method == "none" else (-300.0 if knowledge else -500.0)
            # conservative:4 differs from its siblings only in seed 1's deployment success
            bump = 0.02 if knowledge == "conservative:4" and s.seed == 1 else 0.0
            summary = {"train_failure": 1000 + 10 * s.seed + shift,
                       "deploy_success": 0.5 + bump,
                       "started": "2026-12-22T00:00:00+00:00"}
            if knowledge:
                summary.update(knowledge_skill=float(knowledge.split(":")[1]) / 10,
                               knowledge_skill_exact=0.35, knowledge_brier=0.05,
                               knowledge_reliability=0.01)
            rows.append(_export_row(s, **summary))
    df = ex.parse(ex.to_text(rows))
    pts = page.points(df)
    assert page.coinciding(pts) == [("shield τ=0.1", ["conservative:0.5", "conservative:2"])]
    text = "\n".join(page.section_markdown(("gridworld-intermediate", "ppo", "{}", "smoke",
                                            16384), df, None))
    assert ("`shield τ=0.1` gave the same result on every seed, in every compared metric, "
            "with `conservative:0.5`, `conservative:2`:") in text


def _pair(kind, metric, first, second, shift, p):
    from dio_bench.report.stats import Estimate
    return {"kind": kind, "metric": metric, "first": first, "second": second,
            "shift": Estimate(shift, shift - 1, shift + 1, 9), "p_holm": p}


def test_the_most_graceful_method_must_beat_every_other_in_the_metrics_direction():
    """Every-alternative: one undecided pair leaves a cell without a winner; a lower loss wins
    on failures, a higher one on success; the carry rule counts cells and keeps ties."""
    from dio_bench.report import knowledge as page

    grace = pd.DataFrame([
        # failures (lower is better): a loses less than b and than c, both decided
        _pair("noisy", "train_failure", "a", "b", -5.0, 0.01),
        _pair("noisy", "train_failure", "a", "c", -3.0, 0.04),
        _pair("noisy", "train_failure", "b", "c", +1.0, 0.50),
        # success (higher is better): c beats a and b, but c against a is not decided
        _pair("noisy", "deploy_success", "a", "b", +0.1, 0.01),
        _pair("noisy", "deploy_success", "a", "c", -0.2, 0.06),
        _pair("noisy", "deploy_success", "b", "c", -0.3, 0.01),
        # success: b is second in both of its pairs and beats both
        _pair("delayed", "deploy_success", "a", "b", -0.2, 0.01),
        _pair("delayed", "deploy_success", "b", "c", +0.2, 0.02),
        _pair("delayed", "deploy_success", "a", "c", +0.0, 0.90),
    ])
    verdict = page.most_graceful(grace, 0.05)
    most = {(v.kind, v.metric): v.most for v in verdict.itertuples()}
    assert most == {("noisy", "train_failure"): "a", ("noisy", "deploy_success"): "",
                    ("delayed", "deploy_success"): "b"}
    assert set(verdict["rivals"]) == {2}
    assert page.carried(verdict) == (["a", "b"], 1)
    assert page.carried(verdict[verdict["most"] == ""]) == ([], 0)


def test_the_noisy_sensor_is_the_channel_its_docstring_states(grid):
    """Against a plain reading of the rule (one draw per fact, then per universe atom): the
    same facts, in the same order, for the same seed."""
    from dio_bench.knowledge import Noisy

    s, oracle, _ = grid
    env = s.env()
    env.reset(seed=4)
    universe = list(oracle.pack.inputs)
    rng = np.random.default_rng([11, Noisy.SALT])
    sensor = NoisyPerception(s.adapter, oracle.pack, 0.2, 11)
    for step in range(300):
        action = step % 4
        true = s.adapter(env.unwrapped, action)
        draws = rng.random(len(true) + len(universe))
        present = {f.rstrip(".") for f in true if f.rstrip(".") in universe}
        want = [f for k, f in enumerate(true)
                if f.rstrip(".") not in universe or draws[k] >= 0.2]
        want += [a + "." for j, a in enumerate(universe)
                 if a not in present and draws[len(true) + j] < 0.2]
        assert sensor(env.unwrapped, action) == want
        _, _, done, trunc, _ = env.step(action)
        if done or trunc:
            env.reset(seed=step)


def test_the_delayed_sensor_reads_the_state_k_steps_back_in_the_episode(grid):
    """Against a plain history of the adapter's facts: at step t of an episode, for action a,
    the facts of step max(t - k, 0) for a; a new episode starts its history anew; a state no
    one observed is read as it is; it is one of the kinds, with its own trial id."""
    s, oracle, _ = grid
    env = s.env()
    k = 2
    sensor = Degradation.parse(f"delayed:{k}").adapter(s.adapter, oracle.pack, seed=0)
    assert isinstance(sensor, DelayedPerception)
    other = s.env()
    other.reset(seed=9)
    assert sensor(other.unwrapped, 1) == s.adapter(other.unwrapped, 1)  # never observed
    env.reset(seed=4)
    history: list[list[list[str]]] = []
    start, episodes, differ = True, 0, 0
    for step in range(400):
        observe(sensor, [env.unwrapped], [start], env.action_space)
        if start:
            history = []
        history.append([s.adapter(env.unwrapped, a) for a in range(env.action_space.n)])
        action = step % 3
        want = history[max(len(history) - 1 - k, 0)]
        assert [sensor(env.unwrapped, a) for a in range(env.action_space.n)] == want
        differ += want[action] != s.adapter(env.unwrapped, action)
        _, _, done, trunc, _ = env.step(action)
        start = bool(done or trunc)
        if start:
            episodes += 1
            env.reset(seed=100 + step)
    assert episodes >= 3 and differ > 50  # the delay is seen, over several episodes
    with pytest.raises(DioError, match="Discrete action space"):
        import gymnasium as gym
        observe(sensor, [env.unwrapped], [True], gym.spaces.Box(0, 1, (2,)))


def test_a_delayed_trial_trains_through_its_sensor():
    """The training environment of a delayed arm tells its sensor every state its slots
    reach (the facts the reward reads are k steps old); a plain arm's is left alone."""
    from dio_bench.harness.trial import build_model
    from dio_bench.shaping import VecPerception

    spec = next(x for x in plan(SCENARIO, betas=[1], seeds=1, budget="smoke",
                                knowledge=["delayed:3"]) if x.method == "dio")
    model = build_model(spec, get(SCENARIO))
    env = model.get_env()
    while not isinstance(env, VecPerception):
        env = env.venv
    sensor = env.adapter
    assert isinstance(sensor, DelayedPerception) and sensor.k == 3
    model.learn(total_timesteps=256)
    states = [entry[1] for entry in sensor._states.values()]
    # every slot holds at most k + 1 states (fewer where its episode began lately)
    assert len(states) == env.num_envs and all(1 <= len(d) <= 4 for d in states)
    assert sum(len(d) == 4 for d in states) > env.num_envs // 2
    plain = next(x for x in plan(SCENARIO, betas=[1], seeds=1, budget="smoke")
                 if x.method == "dio")
    env = build_model(plain, get(SCENARIO)).get_env()
    while hasattr(env, "venv"):
        assert not isinstance(env, VecPerception)
        env = env.venv
