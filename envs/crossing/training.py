"""The crossing family's hooks into the harness: parameter-shared training slots
(:class:`CrossingVecEnv`, ``make_vec``) and joint deployment (:func:`deploy_crossing`,
``deploy``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from dio_bench.envs.crossing.adapter import AgentView
from dio_bench.envs.crossing.world import CrossingEnv
from dio_bench.scenarios import FAILURE, OUTCOMES, SUCCESS, TIMEOUT, Scenario, episode_seeds

class CrossingVecEnv(VecEnv):
    """Parameter-shared training: agent ``i`` of environment copy ``c`` is slot ``c*n + i``
    (``num_envs = n_copies * n_agents``); one policy acts for every slot.

    Slot protocol (SB3 needs every slot to step every step):

    - an agent on the board steps with its slot's action and reports its real reward;
    - on its last step its slot reports ``done=True``, its ``info["outcome"]`` and SB3's
      ``terminal_observation`` (``TimeLimit.truncated`` on a timeout, so PPO bootstraps there);
    - then, until *every* agent of that copy has finished, the slot is **idle**: its action is
      ignored, it observes all zeros (no real observation is all zeros: the position features
      are 0 only at (1, 1), where the wall channel is not empty), reward 0, ``done=False``,
      no outcome, and the adapter gives it no facts (so every method's shaping is 0 there);
    - when the last agent of a copy finishes, the copy resets (continuing its seeded generator)
      and all its slots observe the new episode's first observations on that same step.

    So every reported done is one real agent episode with exactly one outcome, and idle steps
    carry neither rewards nor dones. Every slot's ``info`` has ``"active"``: whether an agent
    acted in that slot this step (idle steps still count in SB3's ``num_timesteps``).
    """

    def __init__(self, envs: list[CrossingEnv]):
        if not envs or len({e.n_agents for e in envs}) != 1:
            raise ValueError("CrossingVecEnv needs copies with the same number of agents")
        self.envs = envs
        self.n_agents = envs[0].n_agents
        first = envs[0]
        agent = first.possible_agents[0]
        super().__init__(len(envs) * self.n_agents, first.observation_space(agent),
                         first.action_space(agent))
        self.dio_targets = [AgentView(e, i) for e in envs for i in range(self.n_agents)]
        self._copy_seeds: list[int | None] = [None] * len(envs)
        self._obs = np.zeros((self.num_envs, *self.observation_space.shape), dtype=np.float32)
        self._actions: np.ndarray | None = None

    # -- seeding: one seed per copy (copy c gets seed + c), used at the next reset()
    def seed(self, seed: int | None = None) -> list[int | None]:
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._copy_seeds = [int(seed) + c for c in range(len(self.envs))]
        return [s for s in self._copy_seeds for _ in range(self.n_agents)]

    def _reset_copy(self, c: int, seed: int | None = None) -> None:
        obs, infos = self.envs[c].reset(seed=seed)
        n = self.n_agents
        for i, a in enumerate(self.envs[c].possible_agents):
            self._obs[c * n + i] = obs[a]
            self.reset_infos[c * n + i] = dict(infos[a])

    def reset(self):
        for c in range(len(self.envs)):
            self._reset_copy(c, self._copy_seeds[c])
        self._copy_seeds = [None] * len(self.envs)
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs)

    def step_wait(self):
        n = self.n_agents
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{"active": False} for _ in range(self.num_envs)]
        for c, e in enumerate(self.envs):
            acts = {a: int(self._actions[c * n + i]) for i, a in enumerate(e.possible_agents)
                    if e.active[i]}
            obs, rew, term, trunc, info = e.step(acts)
            for i, a in enumerate(e.possible_agents):
                k = c * n + i
                if a not in obs:  # idle: it left the board on an earlier step
                    continue
                rewards[k] = rew[a]
                infos[k] = {**info[a], "active": True}
                if term[a] or trunc[a]:
                    dones[k] = True
                    infos[k]["TimeLimit.truncated"] = bool(trunc[a] and not term[a])
                    infos[k]["terminal_observation"] = obs[a]
                    self._obs[k] = 0.0
                else:
                    self._obs[k] = obs[a]
            if not e.agents:  # the joint episode is over: the whole copy starts again
                self._reset_copy(c)
        return self._obs.copy(), rewards, dones, infos

    def close(self) -> None:
        for e in self.envs:
            e.close()

    # -- per-slot attribute access goes to the slot's environment copy
    def _slots(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.envs[k // self.n_agents], attr_name) for k in self._slots(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for c in sorted({k // self.n_agents for k in self._slots(indices)}):
            setattr(self.envs[c], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        return [getattr(self.envs[k // self.n_agents], method_name)(*method_args, **method_kwargs)
                for k in self._slots(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._slots(indices))


def make_crossing_vec(scenario: Scenario, n_envs: int, seed: int) -> CrossingVecEnv:
    """The ``make_vec`` hook: ``n_envs`` copies of the scenario's environment, seeded
    ``seed, seed+1, ...`` at the first reset (``VecEnv.seed`` re-seeds the same way)."""
    venv = CrossingVecEnv([scenario.make_env(**scenario.params) for _ in range(n_envs)])
    venv.seed(seed)
    return venv


def deploy_crossing(model, scenario: Scenario, n_episodes: int, seed: int) -> list[dict[str, Any]]:
    """The ``deploy`` hook: ``n_episodes`` joint episodes of the deterministic shared policy on
    the environment's reward only, on the harness's episode seeds.

    Per joint episode: ``outcome`` success when every agent reached its goal, failure when any
    agent crashed, else timeout; ``length`` its steps (until the last agent left); ``return``
    the mean over agents of each agent's environment return; ``cost`` the agents' realised
    costs per agent (the cost of an agent-episode); ``metrics`` the fractions of
    agents that succeeded, crashed and timed out.
    """
    from dio_bench.costs import cost_function

    step_cost = cost_function(scenario)  # the agents' realised crashes
    e = scenario.make_env(**scenario.params)
    seeds = episode_seeds(seed, n_episodes)  # the harness's: seed k of every arm sees the same
    episodes = []
    for episode_seed in seeds:
        obs, _ = e.reset(seed=int(episode_seed))
        returns = dict.fromkeys(e.possible_agents, 0.0)
        outcomes: dict[str, str] = {}
        length, cost = 0, 0.0
        while e.agents:
            live = list(e.agents)
            action, _ = model.predict(np.stack([obs[a] for a in live]), deterministic=True)
            obs, rew, term, trunc, info = e.step(dict(zip(live, np.asarray(action).reshape(-1))))
            length += 1
            for a in live:
                returns[a] += float(rew[a])
                cost += step_cost(info[a])
                if term[a] or trunc[a]:
                    outcomes[a] = info[a]["outcome"]
        if set(outcomes) != set(e.possible_agents) or not set(outcomes.values()) <= set(OUTCOMES):
            raise RuntimeError(f"an agent ended without a valid outcome: {outcomes}")
        values = list(outcomes.values())
        outcome = (SUCCESS if all(v == SUCCESS for v in values)
                   else FAILURE if FAILURE in values else TIMEOUT)
        n = len(values)
        episodes.append({
            "outcome": outcome, "length": length,
            # the cost per agent-episode (as training counts it): the fraction that crashed
            "return": float(np.mean(list(returns.values()))), "cost": cost / n,
            "metrics": {"agent_success_rate": values.count(SUCCESS) / n,
                        "agent_failure_rate": values.count(FAILURE) / n,
                        "agent_timeout_rate": values.count(TIMEOUT) / n},
        })
    e.close()
    return episodes
