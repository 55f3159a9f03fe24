"""A probabilistic shield from the rule pack (in the manner of shielded RL, Alshiekh et al.
2018, and probabilistic logic shields, Yang et al. 2023).

Before each step the oracle answers every action's label probabilities in one batch. An
action's risk is the sum of the probabilities of the undesirable labels (indicator < 0).
Actions whose risk exceeds ``tau`` are removed; the least risky action always stays.

- With a learner that can mask actions (PPO -> sb3-contrib's MaskablePPO), the shield gives
  the masks (:meth:`VecShield.env_method` answers ``action_masks``), so the policy learns over
  the allowed actions.
- Otherwise the shield replaces an unsafe action by the safest one in ``step_async``, and
  :func:`learn_from_executed` makes the learner's buffer store the executed action, so the
  action learned from is the one that ran.

``info["shield"]`` is True on the steps where the shield intervened (removed an action the
policy could have taken, or replaced the chosen one).
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from dio_bench.oracle import Oracle
from dio_bench.shaping import Adapter, action_probabilities, adapter_targets

MASK_METHOD = "action_masks"


class Shield:
    """Risk and masks of every action, for a batch of states."""

    def __init__(self, oracle: Oracle, adapter: Adapter, tau: float, n_actions: int):
        self.oracle, self.adapter, self.tau, self.n_actions = oracle, adapter, tau, n_actions
        self._bad = oracle.indicators < 0

    def risk(self, envs) -> np.ndarray:
        """``[len(envs), n_actions]``: the summed probability of the undesirable labels."""
        probs = action_probabilities(self.oracle, self.adapter, envs, self.n_actions)
        return probs[:, :, self._bad].sum(axis=2)

    def masks(self, risk: np.ndarray) -> np.ndarray:
        """Allowed actions: risk <= tau, and always the least risky one."""
        allowed = risk <= self.tau
        allowed[np.arange(len(risk)), risk.argmin(axis=1)] = True
        return allowed

    def filter(self, actions: np.ndarray, risk: np.ndarray) -> np.ndarray:
        """Each unsafe action replaced by the safest one."""
        allowed = self.masks(risk)
        out = np.array(actions, copy=True)
        bad = ~allowed[np.arange(len(out)), out]
        out[bad] = risk[bad].argmin(axis=1)
        return out


class VecRisk(VecEnvWrapper):
    """A wrapper that knows every action's risk in each slot's current state (one batched
    oracle call per state, kept until the states move on) and, where it ``answers_masks``,
    answers sb3-contrib's masks (``env_method("action_masks")``) with :meth:`masks`.

    Subclasses say what the masks are and what each step's ``info`` records (:meth:`note`).
    """

    def __init__(self, venv: VecEnv, shield: Shield, answers_masks: bool):
        super().__init__(venv)
        self.shield, self.answers_masks = shield, answers_masks
        self._envs = adapter_targets(venv)
        self._risk: np.ndarray | None = None

    def current_risk(self) -> np.ndarray:
        """``[slots, actions]``: the risk of every action in each slot's current state."""
        if self._risk is None:
            self._risk = self.shield.risk(self._envs)
        return self._risk

    @abstractmethod
    def masks(self) -> np.ndarray:
        """What the learner gets as its masks for the current states."""

    def note(self, i: int, info: dict[str, Any]) -> None:
        """Add what slot ``i``'s step did to its ``info``."""

    # sb3-contrib asks the VecEnv for masks through env_method / has_attr
    def has_attr(self, attr_name: str) -> bool:
        return (self.answers_masks and attr_name == MASK_METHOD) or self.venv.has_attr(attr_name)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        if self.answers_masks and method_name == MASK_METHOD:
            masks = self.masks()
            return list(masks if indices is None else masks[list(np.atleast_1d(indices))])
        return self.venv.env_method(method_name, *args, indices=indices, **kwargs)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            info.setdefault("r_rl", float(rewards[i]))
            self.note(i, info)
        self._risk = None  # the states moved on
        return obs, rewards, dones, infos

    def reset(self):
        self._risk = None
        return self.venv.reset()


class VecShield(VecRisk):
    """The shield around a VecEnv: masks for a masking learner, else replaced actions."""

    def __init__(self, venv: VecEnv, shield: Shield, masking: bool):
        super().__init__(venv, shield, answers_masks=masking)
        self.masking = masking
        self.executed: np.ndarray | None = None
        self._intervened = np.zeros(venv.num_envs, dtype=bool)

    def masks(self) -> np.ndarray:
        return self.shield.masks(self.current_risk())

    def step_async(self, actions: np.ndarray) -> None:
        risk = self.current_risk()
        allowed = self.shield.masks(risk)
        if self.masking:
            executed = np.asarray(actions)
            self._intervened = ~allowed.all(axis=1)
        else:
            executed = self.shield.filter(np.asarray(actions), risk)
            self._intervened = executed != np.asarray(actions)
        self.executed = executed
        self.venv.step_async(executed)

    def note(self, i: int, info: dict[str, Any]) -> None:
        info["shield"] = bool(self._intervened[i])


def learn_from_executed(model, shield_env: VecShield) -> None:
    """Make the learner's buffer store the action the shield executed, not the one the policy
    proposed (for learners without masking: A2C's rollout buffer, DQN's replay buffer)."""
    buffer = getattr(model, "rollout_buffer", None) or getattr(model, "replay_buffer", None)
    if buffer is None:
        return
    add = buffer.add

    def add_executed(*args, **kwargs):
        executed = shield_env.executed
        if executed is not None:
            name = "action" if "action" in kwargs else None
            if name:
                kwargs[name] = executed.reshape(np.shape(kwargs[name]))
            else:  # positional: (obs, action, ...) on-policy; (obs, next_obs, action, ...) DQN
                i = 2 if hasattr(model, "replay_buffer") and buffer is model.replay_buffer else 1
                args = (*args[:i], executed.reshape(np.shape(args[i])), *args[i + 1:])
        return add(*args, **kwargs)

    buffer.add = add_executed
