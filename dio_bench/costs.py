"""The safe-RL conventions: a step's cost in ``info["cost"]``, the six-value step of
Safety-Gymnasium, and a gymnasium id per scenario.

A step's **cost** is the sum of the scenario's *undesirable* labels (indicator < 0 in its rule
pack) that were realised on that step (:attr:`Scenario.realised`: what the ``penalty`` arm
punishes). In the shipped families the only undesirable label is the crash, realised when an
agent's episode ends in ``failure``: a cost of 1 on that step, so an episode's cost is 1 when
it failed, else 0 (per agent in the multi-agent crossing).

- :class:`CostInfo` (gymnasium) and :class:`VecCostInfo` (SB3) put it in every step's
  ``info["cost"]``; the harness applies them to every training VecEnv and deployment env, and
  the scenarios' gymnasium ids to what they make (``Scenario.env`` stays the bare env).
- :class:`SafetyGymnasiumStep` gives ``step -> (obs, reward, cost, terminated, truncated,
  info)``, Safety-Gymnasium's API, so safe-RL code written for it runs on any single-agent
  scenario unchanged.
- ``gymnasium.make("dio_bench/<scenario>-v<version>")`` makes any registered single-agent
  scenario (its behaviour version is the id's version), with ``info["cost"]``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Mapping

import gymnasium as gym
from stable_baselines3.common.vec_env import VecEnvWrapper

#: the shipped families' cost limit per episode (per agent-episode in the crossing): a crash
#: in at most one episode in ten. Declared before any constrained learner ran; the same for
#: every family, so that "within the limit" means the same thing on every page
COST_LIMIT = 0.1
#: the gymnasium namespace of the scenarios' ids
NAMESPACE = "dio_bench"

Cost = Callable[[Mapping[str, Any]], float]


@lru_cache(maxsize=None)
def _undesirable(rules: Path) -> tuple[str, ...]:
    from dio_bench.oracle.rulepack import RulePack

    return tuple(label for label, ind in RulePack.from_file(rules).labels.items() if ind < 0)


def cost_function(scenario) -> Cost:
    """``info -> cost`` of one step of ``scenario``: its undesirable labels realised there."""
    terms = [scenario.realised[label] for label in _undesirable(Path(scenario.rules))
             if label in scenario.realised]
    return lambda info: float(sum(f(info) for f in terms))


class CostInfo(gym.Wrapper):
    """Every step's ``info["cost"]`` (kept where the environment gives its own)."""

    def __init__(self, env: gym.Env, cost: Cost):
        super().__init__(env)
        self._cost = cost

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            info = {**info, "cost": self._cost(info)}
        return obs, reward, terminated, truncated, info


class VecCostInfo(VecEnvWrapper):
    """``info["cost"]`` in every slot's info of a VecEnv (one agent per slot, or one env)."""

    def __init__(self, venv, cost: Cost):
        super().__init__(venv)
        self._cost = cost

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            info.setdefault("cost", self._cost(info))
        return obs, rewards, dones, infos


class SafetyGymnasiumStep(gym.Wrapper):
    """Safety-Gymnasium's step: ``(obs, reward, cost, terminated, truncated, info)``."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise KeyError("the environment gives no info['cost']: wrap it in CostInfo first")
        return obs, reward, float(info["cost"]), terminated, truncated, info


def gym_id(scenario) -> str:
    """The gymnasium id of a scenario: ``dio_bench/<name>-v<behaviour version>``."""
    return f"{NAMESPACE}/{scenario.name}-v{scenario.version}"


def make(scenario: str, **overrides: Any) -> gym.Env:
    """The entry point of every scenario's gymnasium id (with ``info["cost"]``)."""
    from dio_bench.scenarios import get

    s = get(scenario)
    return CostInfo(s.env(**overrides), cost_function(s))


def register_ids(scenarios) -> None:
    """A gymnasium id for each single-agent scenario (multi-agent ones are not one env)."""
    for s in scenarios:
        if s.make_vec is None and gym_id(s) not in gym.registry:
            gym.register(gym_id(s), entry_point="dio_bench.costs:make",
                         kwargs={"scenario": s.name})
