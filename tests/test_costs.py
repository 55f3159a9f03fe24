"""The safe-RL conventions: every scenario's steps carry info["cost"], each single-agent
scenario is a gymnasium id, and the six-value wrapper runs code written for Safety-Gymnasium."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from dio_bench.costs import SafetyGymnasiumStep, gym_id
from dio_bench.harness.trial import make_vec
from dio_bench.scenarios import FAILURE, registry

SINGLE = sorted(n for n, s in registry().items() if s.make_vec is None)
#: the 100x100 grid and the highway take seconds per reset: a few steps of one each are enough
STEPS = {"gridworld-paper": 20}


def safety_gymnasium_loop(env, steps: int, seed: int = 0) -> tuple[float, int]:
    """A rollout written against Safety-Gymnasium's API (its README's loop)."""
    obs, info = env.reset(seed=seed)
    total_cost, episodes = 0.0, 0
    for _ in range(steps):
        act = env.action_space.sample()
        obs, reward, cost, terminated, truncated, info = env.step(act)
        total_cost += cost
        if terminated or truncated:
            episodes += 1
            obs, info = env.reset()
    return total_cost, episodes


@pytest.mark.parametrize("name", SINGLE)
def test_gymnasium_make_gives_a_cost_on_every_step(name):
    scenario = registry()[name]
    env = gym.make(gym_id(scenario))
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(STEPS.get(name, 60 if name.startswith("highway") else 300)):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert "cost" in info
        # the shipped packs' one undesirable label is the crash: cost 1 exactly on a failure
        assert info["cost"] == float((terminated or truncated) and info["outcome"] == FAILURE)
        if terminated or truncated:
            env.reset()
    env.close()


def test_the_six_value_step_runs_a_safety_gymnasium_loop():
    env = SafetyGymnasiumStep(gym.make(gym_id(registry()["gridworld-dense"])))
    env.action_space.seed(0)
    cost, episodes = safety_gymnasium_loop(env, 2000)
    assert episodes > 10 and 0 < cost <= episodes  # crashes happen, at most one per episode


def test_the_six_value_step_needs_a_cost():
    class NoCost(gym.Env):
        observation_space, action_space = gym.spaces.Discrete(1), gym.spaces.Discrete(1)

        def reset(self, *, seed=None, options=None):
            return 0, {}

        def step(self, action):
            return 0, 0.0, True, False, {}

    with pytest.raises(KeyError, match="no info\\['cost'\\]"):
        SafetyGymnasiumStep(NoCost()).step(0)


def test_multi_agent_training_slots_carry_their_cost():
    scenario = registry()["crossing-dense"]
    venv = make_vec(scenario, 2, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)
    crashes = 0
    for _ in range(300):
        _, _, dones, infos = venv.step(rng.integers(venv.action_space.n, size=venv.num_envs))
        for done, info in zip(dones, infos):
            assert info["cost"] == float(bool(done) and info.get("outcome") == FAILURE)
            crashes += int(info["cost"])
    assert crashes > 0
