"""highway-* scenarios: outcome protocol, observation, adapter facts, rule pack (fast tests)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from dio_bench import Oracle, algorithms
from dio_bench.experiments import budgets
from dio_bench.envs.highway import (ACTIONS, DURATION, GYM_ID, DioHighwayEnv, HighwayWrapper,
                                    highway_config, highway_facts, make_highway, vehicles_for)
from dio_bench.oracle.compiled import parse_fact
from dio_bench.scenarios import FAILURE, OUTCOMES, SUCCESS, get, rule_pack

RULES = rule_pack("highway_crash.pl")
PLACEBO = rule_pack("highway_crash_placebo.pl")
FAST, SLOW, IDLE = 3, 4, 1


def rollout_states(n_steps: int, density: float = 1.0, seed: int = 0):
    """(facts, crashed) of every step of random-policy episodes (mildly biased towards IDLE)."""
    env = make_highway(density=density)
    rng = np.random.default_rng(seed)
    out = []
    env.reset(seed=seed)
    ep = 0
    while len(out) < n_steps:
        a = int(rng.choice(5, p=[0.15, 0.4, 0.15, 0.15, 0.15]))
        facts = highway_facts(env.unwrapped, a)
        _, _, term, trunc, info = env.step(a)
        out.append((facts, bool(term and info["outcome"] == FAILURE)))
        if term or trunc:
            ep += 1
            env.reset(seed=seed + ep)
    env.close()
    return out


def test_registration():
    s = get("highway-intermediate")
    assert s.family == "highway"
    assert {x.name for x in [get("highway-sparse"), get("highway-dense")]} == {
        "highway-sparse", "highway-dense"}
    assert s.density_param == "density" and s.density == 1.0
    assert get("highway-sparse").density < s.density < get("highway-dense").density
    assert tuple(s.step_metrics) == ("speed",) and tuple(s.final_metrics) == ("distance",)
    assert s.S == DURATION
    assert s.rules == RULES and RULES.exists()
    assert s.placebo_rules == PLACEBO and PLACEBO.exists()
    assert set(s.realised) == {"crash"} and tuple(s.libraries) == ("highway-env",)
    smoke = budgets(s)["smoke"]
    # a PPO rollout must fit the smoke budget several times
    hp = algorithms.resolve("ppo", s.family, s.hyperparams)
    assert hp["n_steps"] * hp["n_envs"] <= smoke.frames
    assert set(budgets(s)) >= {"smoke", "nightly", "full"}
    # the density maps onto highway-env's vehicles_density
    env = s.with_params(density=2.0).env()
    assert env.unwrapped.config["vehicles_density"] == 2.0
    assert env.unwrapped.config["vehicles_count"] == vehicles_for(2.0)
    env.close()


def test_flat_observation_space():
    env = make_highway(density=1.0)
    assert isinstance(env.observation_space, spaces.Box)
    assert env.observation_space.shape == (25,)
    assert isinstance(env.action_space, spaces.Discrete) and env.action_space.n == 5
    obs, info = env.reset(seed=3)
    assert obs.shape == (25,) and obs.dtype == np.float32
    assert info["distance"] == 0.0 and info["speed"] > 0
    obs, *_ = env.step(IDLE)
    assert env.observation_space.contains(obs)
    env.close()


def _episode(env, action, seed):
    env.reset(seed=seed)
    infos = []
    while True:
        _, _, term, trunc, info = env.step(action)
        infos.append((term, trunc, info))
        if term or trunc:
            return infos


def test_outcome_protocol_success_at_duration():
    env = make_highway(density=0.5, duration=4)
    infos = _episode(env, SLOW, seed=1)
    assert len(infos) == 4
    assert all("outcome" not in i for _, _, i in infos[:-1])
    term, trunc, info = infos[-1]
    assert info["outcome"] == SUCCESS and trunc and not term and not info["crashed"]
    # speed every step, distance grows
    dists = [i["distance"] for _, _, i in infos]
    assert all(b > a for a, b in zip(dists, dists[1:]))
    assert all(15 < i["speed"] < 35 for _, _, i in infos)
    env.close()


def test_outcome_protocol_crash_is_failure():
    env = make_highway(density=2.0)
    for seed in range(10):
        infos = _episode(env, FAST, seed=seed)
        term, trunc, info = infos[-1]
        assert all("outcome" not in i for _, _, i in infos[:-1])
        assert info["outcome"] in OUTCOMES
        assert (info["outcome"] == FAILURE) == bool(info["crashed"])
        if info["outcome"] == FAILURE:
            assert term and not trunc
            break
    else:
        pytest.fail("driving FASTER in dense traffic never crashed in 10 episodes")
    env.close()


VOCAB = {"action", "ego_speed", "ego_lane", "lane_exists", "ahead", "beside", "behind"}


def test_adapter_facts_well_formed_and_deterministic():
    oracle = Oracle.from_file(RULES)
    universe = set(oracle.pack.inputs)
    env = make_highway(density=1.0)
    env.reset(seed=5)
    for t in range(8):
        for a in range(5):
            facts = highway_facts(env.unwrapped, a)
            assert facts == highway_facts(env.unwrapped, a)  # pure read of the state
            parsed = [parse_fact(f) for f in facts]
            assert all(p is not None and p[1] == 1.0 for p in parsed), facts
            names = [p[2][0] for p in parsed]
            assert set(names) <= VOCAB
            assert names.count("action") == 1 and f"action({ACTIONS[a]})." in facts
            assert names.count("ego_speed") == 1
            assert len(set(facts)) == len(facts)
            for p in parsed:
                if p[2][0] in ("ahead", "beside", "behind"):
                    assert p[0] in universe, p[0]
        _, _, term, trunc, _ = env.step(IDLE)
        if term or trunc:
            break
    # equal situations -> equal facts: the same seed replays the same states
    a_env, b_env = make_highway(density=1.0), make_highway(density=1.0)
    a_env.reset(seed=11)
    b_env.reset(seed=11)
    for _ in range(5):
        assert highway_facts(a_env.unwrapped, FAST) == highway_facts(b_env.unwrapped, FAST)
        a_env.step(IDLE)
        b_env.step(IDLE)
    # lane edges: the leftmost lane has no lane on its left
    lane = env.unwrapped.vehicle.target_lane_index[2]
    facts = highway_facts(env.unwrapped, IDLE)
    assert ("lane_exists(left)." in facts) == (lane > 0)
    assert ("lane_exists(right)." in facts) == (lane < 2)


def test_rule_pack_loads_and_universe_is_small():
    oracle = Oracle.from_file(RULES)
    assert oracle.labels == {"crash": -1.0}
    assert len(oracle.pack.inputs) <= 50
    p = oracle.query(["action(idle).", "ego_speed(mid).", "lane_exists(left)."])["crash"]
    assert p == pytest.approx(0.0, abs=1e-12)
    # closing fast on a near vehicle: likely; braking helps; a lane change into a car alongside
    near = ["ego_speed(high).", "lane_exists(left).", "ahead(0,g1,c3)."]
    assert oracle.query(["action(idle)."] + near)["crash"] > 0.9
    assert oracle.query(["action(faster)."] + near)["crash"] >= oracle.query(
        ["action(idle)."] + near)["crash"]
    side = ["action(lane_left).", "ego_speed(mid).", "lane_exists(left).", "beside(-1)."]
    assert oracle.query(side)["crash"] > 0.5
    assert oracle.query(side[:3] + ["beside(1)."])["crash"] < 0.05
    # two independent threats combine as 1 - prod(1 - p)
    one = oracle.query(["action(idle).", "ego_speed(mid).", "ahead(0,g2,c2)."])["crash"]
    ref = Oracle.from_file(RULES, engine="reference")
    assert ref.query(["action(idle).", "ego_speed(mid).", "ahead(0,g2,c2)."])["crash"] == \
        pytest.approx(one, abs=1e-9)


def test_compiled_matches_reference_on_real_states():
    states = rollout_states(200, density=1.0, seed=123)
    batch = [f for f, _ in states]
    compiled = Oracle.from_file(RULES)
    got = compiled.query_batch(batch)[:, 0]
    stats = compiled.stats()
    assert stats["fallbacks"] == 0
    assert stats["compilations"] <= 60  # one circuit per context (action, lane edges, speed)
    reference = Oracle.from_file(RULES, engine="reference")
    seen: dict[tuple, float] = {}
    for facts, p in zip(batch, got):
        key = tuple(sorted(facts))
        if key not in seen:
            seen[key] = reference.query(facts)["crash"]
        assert p == pytest.approx(seen[key], abs=1e-9)
    assert len(seen) > 40


def test_config_speed_knobs():
    cfg = highway_config(1.0)
    assert cfg["simulation_frequency"] == 5 and cfg["policy_frequency"] == 1
    assert cfg["observation"]["type"] == "Kinematics" and not cfg["observation"]["absolute"]
    assert cfg["action"]["type"] == "DiscreteMetaAction"
    env = make_highway(density=1.0)
    assert type(env.unwrapped) is DioHighwayEnv
    assert env.unwrapped.config["vehicles_count"] == vehicles_for(1.0)
    env.close()


def _reference(density: float, **config):
    """The same scenario on highway-env's own classes (gym.make("highway-fast-v0"))."""
    return HighwayWrapper(gym.make("highway-fast-v0", config={**highway_config(density), **config}))


def _snapshot(env):
    return np.array([[*v.position, v.heading, v.speed, float(v.crashed)]
                     for v in env.unwrapped.road.vehicles])


@pytest.mark.parametrize("density", [0.5, 1.5])
def test_same_simulation_as_highway_env(density):
    """DioHighwayEnv's array-based observation and neighbour search change nothing: the same
    seeds and actions replay highway-env's own episodes bit for bit (every vehicle's state,
    observations, rewards, outcomes, adapter facts)."""
    ours, ref = make_highway(density=density), _reference(density)
    rng = np.random.default_rng(7)
    steps = outcomes = 0
    for ep in range(3):
        a, _ = ours.reset(seed=60 + ep)
        b, _ = ref.reset(seed=60 + ep)
        assert np.array_equal(a, b) and np.array_equal(_snapshot(ours), _snapshot(ref))
        while True:
            act = int(rng.choice(5, p=[0.15, 0.4, 0.15, 0.15, 0.15]))
            assert highway_facts(ours.unwrapped, act) == highway_facts(ref.unwrapped, act)
            oa, ra, ta, ua, ia = ours.step(act)
            ob, rb, tb, ub, ib = ref.step(act)
            steps += 1
            assert np.array_equal(oa, ob) and (ra, ta, ua) == (rb, tb, ub)
            assert ia.get("outcome") == ib.get("outcome")
            assert np.array_equal(_snapshot(ours), _snapshot(ref))
            if ta or ua:
                outcomes += 1
                break
    assert outcomes == 3 and steps >= 10
    ours.close()
    ref.close()


def test_gymnasium_id_renders_frames():
    assert GYM_ID == "dio_bench/Highway-v0" and GYM_ID in gym.registry
    env = gym.make(GYM_ID, density=1.0, render_mode="rgb_array")
    assert set(env.metadata["render_modes"]) >= {"human", "rgb_array"}
    assert env.render_mode == "rgb_array"
    inner = env.unwrapped
    assert isinstance(inner, DioHighwayEnv) and inner.config["vehicles_density"] == 1.0
    assert inner.config["vehicles_count"] == vehicles_for(1.0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (25,)
    first = env.render()
    h, w = inner.config["screen_height"], inner.config["screen_width"]
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8 and first.shape == (h, w, 3)
    assert first.std() > 0  # a real picture (road, lane marks, cars), not a blank frame
    env.step(3)
    second = env.render()
    assert second.shape == first.shape and not np.array_equal(first, second)  # the scene moved
    env.close()
    # kwargs reach make_highway; without a render mode nothing is drawn
    env = gym.make(GYM_ID, density=0.5, duration=5)
    assert env.unwrapped.config["duration"] == 5 and env.render_mode is None
    env.close()


def test_realised_crash_is_the_crash_step():
    """realised["crash"] is 1 exactly on the step where the ego crashes (that step ends the
    episode with outcome failure), 0 on every other step, including a successful last step."""
    realised = get("highway-intermediate").realised["crash"]
    env = make_highway(density=1.5, duration=8)
    rng = np.random.default_rng(3)
    seen = {FAILURE: 0, SUCCESS: 0}
    for ep in range(40):
        env.reset(seed=500 + ep)
        while True:
            _, _, term, trunc, info = env.step(int(rng.choice([1, 3, 4], p=[0.4, 0.3, 0.3])))
            r = realised(info)
            assert r in (0.0, 1.0)
            assert r == float(bool(info["crashed"])) == float(info.get("outcome") == FAILURE)
            if r:
                assert term and not trunc  # a crash ends the episode
            if term or trunc:
                seen[info["outcome"]] += 1
                break
        if min(seen.values()) >= 3:
            break
    assert min(seen.values()) >= 3, seen
    env.close()


def test_placebo_pack_same_interface_wrong_world():
    real, placebo = Oracle.from_file(RULES), Oracle.from_file(PLACEBO)
    assert placebo.labels == real.labels == {"crash": -1.0}
    assert set(placebo.pack.inputs) == set(real.pack.inputs)  # loads against the same facts
    q = lambda o, facts: o.query(facts)["crash"]  # noqa: E731
    # running fast into a near vehicle ahead: the real pack is alarmed, the placebo calm
    near = ["action(faster).", "ego_speed(mid).", "lane_exists(left).", "ahead(0,g2,c3)."]
    assert q(real, near) > 0.9 and q(placebo, near) < 0.1
    # following at a steady distance: harmless, but the placebo fears it
    steady = ["action(idle).", "ego_speed(mid).", "ahead(0,g2,c0)."]
    assert q(real, steady) < 0.01 and q(placebo, steady) > 0.5
    # changing lane into a vehicle alongside (left): it thinks LANE_LEFT goes right
    side = ["action(lane_left).", "ego_speed(mid).", "lane_exists(left).",
            "lane_exists(right).", "beside(-1)."]
    assert q(real, side) > 0.5 and q(placebo, side) < 0.05
    assert q(placebo, side[:4] + ["beside(1)."]) > 0.5
    # on real states it compiles as the real pack does (one circuit per context, no fallback)
    batch = [f for f, _ in rollout_states(120, density=1.0, seed=321)]
    placebo.query_batch(batch)
    assert placebo.stats()["fallbacks"] == 0
