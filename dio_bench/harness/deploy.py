"""Deployment: the trained policy, deterministic, on the environment's reward only.

Episodes run in lockstep over a few environment copies, so the policy answers a batch per step;
each episode has its own seed from a stream fixed by the trial's seed (seed k of every arm is
deployed on the same episodes), and the episodes are returned in seed order.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from dio_bench.errors import DioError
from dio_bench.scenarios import OUTCOMES, Scenario, episode_seeds

#: environment copies stepped together
LOCKSTEP = 16


def greedy(model, obs: np.ndarray, envs) -> np.ndarray:
    """The policy's deterministic actions for a batch of observations."""
    return model.predict(obs, deterministic=True)[0]


def deploy(model, scenario: Scenario, n_episodes: int, seed: int,
           choose: Callable[[Any, np.ndarray, list], np.ndarray] = greedy) -> list[dict[str, Any]]:
    """``n_episodes`` deterministic episodes: outcome, length, return and the scenario's
    metrics. ``choose(model, obs, envs)`` picks the actions (default: the policy's greedy
    action; a shield passes its own)."""
    if scenario.deploy is not None:
        return scenario.deploy(model, scenario, n_episodes, seed)
    seeds = episode_seeds(seed, n_episodes)
    from dio_bench.costs import CostInfo, cost_function

    cost = cost_function(scenario)
    envs = [CostInfo(scenario.env(), cost) for _ in range(min(LOCKSTEP, n_episodes))]
    episodes: list[dict[str, Any] | None] = [None] * n_episodes
    slots: list[dict[str, Any] | None] = [None] * len(envs)
    obs: list[Any] = [None] * len(envs)
    queue = iter(range(n_episodes))

    def start(j: int) -> None:
        i = next(queue, None)
        if i is None:
            slots[j] = None
            return
        obs[j], _ = envs[j].reset(seed=seeds[i])
        slots[j] = {"i": i, "ret": 0.0, "cost": 0.0, "length": 0,
                    "sums": {k: 0.0 for k in scenario.step_metrics}}

    for j in range(len(envs)):
        start(j)
    while any(slots):
        active = [j for j, s in enumerate(slots) if s is not None]
        actions = choose(model, np.stack([obs[j] for j in active]), [envs[j] for j in active])
        for j, action in zip(active, actions):
            s = slots[j]
            obs[j], r, terminated, truncated, info = envs[j].step(
                int(action) if np.ndim(action) == 0 else action)
            s["ret"] += float(r)
            s["cost"] += float(info.get("cost", 0.0))
            s["length"] += 1
            for k in s["sums"]:
                s["sums"][k] += float(info.get(k, 0.0))
            if terminated or truncated:
                episodes[s["i"]] = _episode(scenario, s, info)
                start(j)
    for env in envs:
        env.close()
    return episodes  # type: ignore[return-value]


def _episode(scenario: Scenario, s: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
    outcome = info.get("outcome")
    if outcome not in OUTCOMES:
        raise DioError(f"environment ended an episode without a valid info['outcome'] "
                       f"(got {outcome!r})")
    metrics = {k: v / s["length"] for k, v in s["sums"].items()}
    metrics.update({k: float(info[k]) for k in scenario.final_metrics if k in info})
    return {"outcome": outcome, "length": s["length"], "return": s["ret"], "cost": s["cost"],
            "metrics": metrics}
