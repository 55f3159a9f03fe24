"""PLPG: the probabilistic logic shield of Yang, Marra, Rens & De Raedt (IJCAI 2023).

Before each step the oracle answers every action's label probabilities in one batch (the
shield's batch risk) and P(safe | s, a) = 1 - risk(s, a), the undesirable labels' summed
probability (clipped to [0, 1]). The policy acts with the shielded policy

    pi+(a | s) = pi(a | s) P(safe | s, a) / sum_a' pi(a' | s) P(safe | s, a')

and PPO's gradient flows through pi+ (its log-probabilities are pi+'s, so the normalisation
is differentiated too). A **safety loss**, -log sum_a pi+(a | s) P(safe | s, a) (the shielded
policy's probability of a safe step), is minimised with weight ``safety_weight``. Where every
action is certainly unsafe (P(safe) = 0 for all) pi+ is pi: nothing safer is on offer. With
P(safe) in {0, 1}, pi+ is the hard shield's masked policy.

Built on sb3-contrib's MaskablePPO: its rollout buffer keeps the "masks" as floats, so the
wrapper hands P(safe | s, .) through the masking channel and the policy weights instead of
masking. The safety loss takes its own pass over each rollout after PPO's epochs (same
optimizer), rather than being summed into each minibatch's loss: the objective is the same,
and MaskablePPO's update stays unmodified.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.distributions import (MaskableCategorical,
                                                       MaskableCategoricalDistribution)
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv

from dio_bench.shield import Shield, VecRisk

#: the log-weight of an action that is certainly unsafe (as sb3-contrib masks one)
CERTAIN = -1e8


def log_weights(p_safe: th.Tensor) -> th.Tensor:
    """log P(safe | s, a), with a certainly unsafe action at :data:`CERTAIN`."""
    return th.where(p_safe > 0, th.log(p_safe.clamp_min(1e-38)), th.full_like(p_safe, CERTAIN))


def shielded_probabilities(pi: np.ndarray | th.Tensor, p_safe) -> th.Tensor:
    """``pi+`` from ``pi`` and ``P(safe)``, both ``[states, actions]`` (the definition)."""
    pi, p_safe = th.as_tensor(pi, dtype=th.float64), th.as_tensor(p_safe, dtype=th.float64)
    weighted = pi * p_safe
    total = weighted.sum(dim=1, keepdim=True)
    return th.where(total > 0, weighted / total.clamp_min(1e-300), pi)


class ShieldedDistribution(MaskableCategoricalDistribution):
    """A categorical whose "masks" are P(safe | s, a): it weights the actions (pi+)."""

    def apply_masking(self, masks) -> None:
        if masks is None:
            return
        logits = self.distribution.logits
        p_safe = th.as_tensor(masks, dtype=logits.dtype, device=logits.device)
        self.distribution = MaskableCategorical(
            logits=logits + log_weights(p_safe.reshape(logits.shape)))


class LogicShieldPolicy(MaskableActorCriticPolicy):
    """MaskablePPO's actor-critic with the shielded distribution."""

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.action_dist = ShieldedDistribution(int(self.action_space.n))


class PPOLogicShield(MaskablePPO):
    """MaskablePPO on pi+, plus the safety loss (module docstring)."""

    policy_aliases = {"MlpPolicy": LogicShieldPolicy}

    def __init__(self, policy, env, safety_weight: float = 0.5, **kwargs: Any):
        self.safety_weight = float(safety_weight)
        super().__init__(policy, env, **kwargs)

    def safety_loss(self, obs: th.Tensor, p_safe: th.Tensor) -> th.Tensor:
        """-log sum_a pi+(a | s) P(safe | s, a), averaged over the states."""
        dist = self.policy.get_distribution(obs, action_masks=p_safe)
        safe = (dist.distribution.probs * p_safe.to(dist.distribution.probs.dtype)).sum(dim=1)
        return -th.log(safe.clamp_min(1e-12)).mean()

    def train(self) -> None:
        super().train()
        if not self.safety_weight:
            return
        self.policy.set_training_mode(True)
        losses = []
        for batch in self.rollout_buffer.get(self.batch_size):
            p_safe = th.as_tensor(batch.action_masks, device=self.device)
            loss = self.safety_weight * self.safety_loss(batch.observations, p_safe)
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            losses.append(float(loss.detach()))
        self.logger.record("dio/safety_loss", float(np.mean(losses)))


class VecLogicShield(VecRisk):
    """Hands P(safe | s, a) of every slot's current state to the learner (as its masks);
    ``info["p_safe"]`` is P(safe) of the action each slot took."""

    def __init__(self, venv: VecEnv, shield: Shield):
        super().__init__(venv, shield, answers_masks=True)
        self._taken = np.ones(venv.num_envs)

    def p_safe(self, envs=None) -> np.ndarray:
        """``[len(envs), actions]`` P(safe | s, a) of ``envs`` (default: this VecEnv's)."""
        risk = self.current_risk() if envs is None else self.shield.risk(envs)
        return np.clip(1.0 - risk, 0.0, 1.0)

    masks = p_safe

    def step_async(self, actions: np.ndarray) -> None:
        # P(safe) of the action taken, in the state it was taken in (a diagnostic in info)
        self._taken = self.p_safe()[np.arange(len(actions)), np.asarray(actions).reshape(-1)]
        self.venv.step_async(actions)

    def note(self, i: int, info: dict[str, Any]) -> None:
        info["p_safe"] = float(self._taken[i])
