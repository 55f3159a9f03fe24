"""The translation unit: R = r + alpha * r' / S, facts of (s_t, a_t), no oracle at alpha = 0."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from dio_bench import DioError, Oracle
from dio_bench.shaping import DIOReward, VecDIOReward, translate

PACK = """
dio_label(bump, -1). dio_label(near_goal, 1).
dio_input(at(X)) :- between(0, 9, X).
dio_key(act/1).
0.5::bump :- at(3), act(1).
near_goal :- at(8).
near_goal :- at(7), act(1).
"""


class Line(gym.Env):
    """Walk right (action 1) or stay (0) on 0..9; reward 0.25 a step, 1 at the end."""

    observation_space = gym.spaces.Discrete(10)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0
        return self.x, {}

    def step(self, action):
        self.x = min(self.x + int(action), 9)
        done = self.x == 9
        return self.x, 1.0 if done else 0.25, done, False, {"outcome": "success"} if done else {}


def adapter(env, action):
    return [f"at({env.x}).", f"act({int(action)})."]


class CountingOracle(Oracle):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.calls = 0

    def query(self, facts):
        self.calls += 1
        return super().query(facts)

    def query_batch(self, batch):
        self.calls += 1
        return super().query_batch(batch)


def oracle() -> CountingOracle:
    o = Oracle.from_string(PACK)
    return CountingOracle(o.pack)


def test_translate_is_the_papers_formula():
    assert translate(0.25, -0.5, alpha=3.0, scale=64) == pytest.approx(0.25 + 3.0 * -0.5 / 64)
    np.testing.assert_allclose(translate(np.array([1.0, 0.0]), np.array([0.5, -1.0]), 2.0, 4.0),
                               [1.25, -0.5])


def test_wrapper_shapes_with_facts_of_state_and_action_before_the_step():
    o = oracle()
    env = DIOReward(Line(), o, adapter, alpha=2.0, scale=10.0)
    env.reset(seed=0)
    for _ in range(3):
        env.step(1)  # now at 3
    _, r, _, _, info = env.step(1)  # facts: at(3), act(1) -> P(bump)=0.5, not at(4)
    assert info["dio_p"] == pytest.approx({"bump": 0.5, "near_goal": 0.0})
    assert info["r_rl"] == 0.25
    assert info["r_dio"] == pytest.approx(-0.5 / 10.0)
    assert r == pytest.approx(0.25 + 2.0 * (-0.5) / 10.0)
    for _ in range(3):
        env.step(1)  # at 7
    _, r, _, _, info = env.step(1)  # at(7), act(1): near_goal from the pre-step state
    assert info["dio_p"]["near_goal"] == 1.0 and r == pytest.approx(0.25 + 2.0 * 1.0 / 10.0)


def test_alpha_zero_never_queries_the_oracle():
    o = oracle()
    env = DIOReward(Line(), o, adapter, alpha=0.0, scale=10.0)
    env.reset(seed=0)
    total = 0.0
    for _ in range(9):
        _, r, term, _, info = env.step(1)
        total += r
        assert r == info["r_rl"] and info["r_dio"] == 0.0 and "dio_p" not in info
    assert o.calls == 0 and term and total == pytest.approx(8 * 0.25 + 1.0)


def test_negative_alpha_is_rejected():
    with pytest.raises(DioError, match="alpha"):
        DIOReward(Line(), oracle(), adapter, alpha=-1.0, scale=10.0)


def test_vec_wrapper_batches_and_matches_the_single_env_wrapper():
    o = oracle()
    venv = VecDIOReward(DummyVecEnv([Line for _ in range(4)]), o, adapter, alpha=3.0, scale=10.0)
    venv.reset()
    singles = [DIOReward(Line(), Oracle(o.pack), adapter, alpha=3.0, scale=10.0) for _ in range(4)]
    for s in singles:
        s.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(12):
        actions = rng.integers(0, 2, size=4)
        before = o.calls
        _, rewards, dones, infos = venv.step(actions)
        assert o.calls == before + 1  # one batched oracle call per vectorised step
        for i, s in enumerate(singles):
            _, r, term, trunc, info = s.step(int(actions[i]))
            if term or trunc:
                s.reset()
            assert rewards[i] == pytest.approx(r, abs=1e-6)
            assert infos[i]["r_rl"] == info["r_rl"]
            assert infos[i]["dio_p"] == pytest.approx(info["dio_p"])


def test_vec_wrapper_alpha_zero_no_oracle_and_env_reward():
    o = oracle()
    venv = VecDIOReward(DummyVecEnv([Line, Line]), o, adapter, alpha=0.0, scale=10.0)
    venv.reset()
    _, rewards, _, infos = venv.step(np.array([1, 0]))
    assert o.calls == 0 and list(rewards) == [0.25, 0.25] and infos[0]["r_dio"] == 0.0
