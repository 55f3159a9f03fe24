"""PPO-Lagrangian (Ray, Achiam & Amodei 2019; OmniSafe's PPOLag), for discrete actions.

Constrained RL: maximise the return J_r subject to the episodic cost J_c <= d (the scenario's
``cost_limit``), through the Lagrangian max_pi min_{lambda >= 0} J_r - lambda (J_c - d):

- a **cost critic** V_c beside the reward critic, fitted to the discounted cost returns;
- **cost advantages** A_c by GAE on the step costs, as A_r on the rewards;
- the policy is PPO's clipped surrogate on A = (A_r - lambda A_c) / (1 + lambda)
  (OmniSafe's form: the division keeps the advantage's scale as lambda grows);
- **lambda** after each rollout from the mean cost of the episodes that ended in it:
  dual ascent lambda <- max(0, lambda + lr (J_c - d)), or the PID form of Stooke, Achiam &
  Abbeel (2020), lambda = max(0, Kp e + Ki I + Kd max(0, J_c - J_c')) with e = J_c - d and
  the integral I <- max(0, I + e).

The step cost is what the method's wrapper (:class:`VecConstraint`) says: the realised one
(``info["cost"]``: the ``lagrangian`` method) or the oracle's expected one,
sum_L P(L | s, a) [I(L) < 0] (``dio-lagrangian``: knowledge as a lower-variance constraint
signal). The reward is the environment's, unshaped. λ is logged (``dio/lambda``) and exported
(``train_lambda_final``, ``train_lambda_mean``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper


@dataclass
class Multiplier:
    """lambda >= 0, moved by each rollout's mean episodic cost against ``limit``."""

    limit: float
    lr: float = 0.05
    value: float = 0.0
    #: (Kp, Ki, Kd) of the PID form; None: plain dual ascent with ``lr``
    pid: tuple[float, float, float] | None = None
    integral: float = 0.0
    previous: float | None = None
    trace: list[float] = field(default_factory=list)

    def update(self, episode_cost: float) -> float:
        error = episode_cost - self.limit
        if self.pid is None:
            self.value = max(0.0, self.value + self.lr * error)
        else:
            kp, ki, kd = self.pid
            self.integral = max(0.0, self.integral + error)
            rise = 0.0 if self.previous is None else max(0.0, episode_cost - self.previous)
            self.value = max(0.0, kp * error + ki * self.integral + kd * rise)
        self.previous = episode_cost
        self.trace.append(self.value)
        return self.value


def gae(costs: np.ndarray, values: np.ndarray, episode_starts: np.ndarray,
        last_values: np.ndarray, last_dones: np.ndarray, gamma: float,
        lam: float) -> np.ndarray:
    """Generalised advantage estimates of a ``[steps, envs]`` rollout of ``costs`` (the same
    recursion SB3 runs on rewards: ``episode_starts[t]`` marks a step that began an episode,
    so the value after the step before it is not bootstrapped)."""
    steps = len(costs)
    adv = np.zeros_like(costs, dtype=np.float64)
    running = np.zeros(costs.shape[1])
    for t in reversed(range(steps)):
        if t == steps - 1:
            alive, after = 1.0 - last_dones, last_values
        else:
            alive, after = 1.0 - episode_starts[t + 1], values[t + 1]
        delta = costs[t] + gamma * after * alive - values[t]
        running = delta + gamma * lam * alive * running
        adv[t] = running
    return adv


def combined_advantages(reward_adv: np.ndarray, cost_adv: np.ndarray, lam: float) -> np.ndarray:
    """The advantage the policy is trained on: (A_r - lambda A_c) / (1 + lambda)."""
    return (reward_adv - lam * cost_adv) / (1.0 + lam)


class VecConstraint(VecEnvWrapper):
    """The step costs a Lagrangian learner constrains, recorded per step and per episode.

    ``expected``: ``(envs, actions) -> costs`` from the oracle, asked before the step (the
    facts are those of (s_t, a_t)); None: the realised ``info["cost"]``. The reward passes
    unchanged (``info["r_rl"]``, ``info["r_dio"] = 0``).
    """

    def __init__(self, venv: VecEnv, multiplier: Multiplier, expected=None, targets=None):
        super().__init__(venv)
        self.multiplier, self.expected, self._targets = multiplier, expected, targets
        self.steps: list[np.ndarray] = []
        self.finished: list[float] = []
        self._episode = np.zeros(venv.num_envs)
        self._pending: np.ndarray | None = None

    def reset(self):
        self._episode[:] = 0.0
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        if self.expected is not None:
            self._pending = self.expected(self._targets, actions)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        cost = (self._pending if self._pending is not None
                else np.array([float(info.get("cost", 0.0)) for info in infos]))
        self._pending = None
        self.steps.append(np.asarray(cost, dtype=np.float64))
        self._episode += cost
        for i, info in enumerate(infos):
            info["r_rl"], info["r_dio"] = float(rewards[i]), 0.0
            info["constraint_cost"] = float(cost[i])
        for i in np.flatnonzero(dones):
            self.finished.append(float(self._episode[i]))
            self._episode[i] = 0.0
        return obs, rewards, dones, infos


def constraint_of(venv) -> VecConstraint:
    """The :class:`VecConstraint` in a VecEnv's wrappers."""
    inner = venv
    while not isinstance(inner, VecConstraint):
        if not isinstance(inner, VecEnvWrapper):
            raise TypeError("PPO-Lagrangian trains on a VecEnv wrapped in VecConstraint "
                            "(the lagrangian methods wrap it)")
        inner = inner.venv
    return inner


class PPOLagrangian(PPO):
    """PPO with a cost critic and a Lagrange multiplier (module docstring)."""

    #: the cost critic's hidden layers and learning rate
    COST_NET: Sequence[int] = (64, 64)
    COST_LR = 1e-3

    def _excluded_save_params(self) -> list[str]:
        # the cost critic trains the policy; the saved (deployed) policy does not need it
        return [*super()._excluded_save_params(), "cost_critic", "cost_optimizer"]

    def _setup_model(self) -> None:
        super()._setup_model()
        size = int(np.prod(self.observation_space.shape))
        layers: list[th.nn.Module] = [th.nn.Flatten()]
        for width in self.COST_NET:
            layers += [th.nn.Linear(size, width), th.nn.Tanh()]
            size = width
        self.cost_critic = th.nn.Sequential(*layers, th.nn.Linear(size, 1)).to(self.device)
        self.cost_optimizer = th.optim.Adam(self.cost_critic.parameters(), lr=self.COST_LR)

    def _cost_values(self, obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            x = th.as_tensor(obs, dtype=th.float32, device=self.device)
            return self.cost_critic(x).squeeze(-1).cpu().numpy()

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int) -> bool:
        constraint = constraint_of(env)
        constraint.steps.clear()
        complete = super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        if not complete:  # stopped at the budget: no update follows
            return complete
        costs = np.stack(constraint.steps[-n_rollout_steps:])
        steps, envs = costs.shape
        obs = rollout_buffer.observations.reshape(steps * envs,
                                                  *rollout_buffer.observations.shape[2:])
        values = self._cost_values(obs).reshape(steps, envs)
        last = self._cost_values(self._last_obs)
        cost_adv = gae(costs, values, rollout_buffer.episode_starts, last,
                       self._last_episode_starts.astype(np.float64), self.gamma,
                       self.gae_lambda)
        self._fit_cost_critic(obs, (cost_adv + values).reshape(-1))
        multiplier = constraint.multiplier
        if constraint.finished:
            multiplier.update(float(np.mean(constraint.finished)))
            constraint.finished.clear()
        rollout_buffer.advantages = combined_advantages(
            rollout_buffer.advantages, cost_adv, multiplier.value).astype(np.float32)
        self.logger.record("dio/lambda", multiplier.value)
        self.logger.record("dio/cost_critic", float(values.mean()))
        return complete

    def _fit_cost_critic(self, obs: np.ndarray, returns: np.ndarray) -> None:
        """``n_epochs`` passes of minibatch regression of V_c on the cost returns."""
        n = len(obs)
        x = th.as_tensor(obs, dtype=th.float32, device=self.device)
        y = th.as_tensor(returns, dtype=th.float32, device=self.device)
        for _ in range(self.n_epochs):
            order = th.as_tensor(np.random.default_rng(self.num_timesteps).permutation(n))
            for start in range(0, n, self.batch_size):
                idx = order[start:start + self.batch_size]
                loss = th.nn.functional.mse_loss(self.cost_critic(x[idx]).squeeze(-1), y[idx])
                self.cost_optimizer.zero_grad()
                loss.backward()
                self.cost_optimizer.step()
