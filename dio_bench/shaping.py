"""The translation unit: oracle answers -> shaped reward, as gymnasium and SB3 VecEnv wrappers.

    r'_DIO = sum_L P(L | s_t, a_t) I(L)      r_DIO = r'_DIO / S      R = r_rl + alpha * r_DIO

The facts are those of (s_t, a_t): the adapter reads the environment *before* it steps. With
alpha = 0 the oracle is never queried. ``info`` carries ``r_rl`` (the environment's reward),
``r_dio`` and, when the oracle was asked, ``dio_p`` (label -> probability), so nothing
downstream can confuse shaped and environment reward.
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from dio_bench.errors import DioError
from dio_bench.oracle import Oracle

Adapter = Callable[[gym.Env, Any], list[str]]


def translate(r_rl: np.ndarray | float, r_prime: np.ndarray | float, alpha: float, scale: float):
    """The paper's translation unit: R = r_rl + alpha * r'_DIO / S."""
    return r_rl + alpha * (r_prime / scale)


def _check(alpha: float, scale: float) -> None:
    if alpha < 0:
        raise DioError(f"alpha must be >= 0, got {alpha:g}")
    if scale <= 0:
        raise DioError(f"the scale S must be > 0, got {scale:g}")


class DIOReward(gym.Wrapper):
    """Shape one environment's reward with an oracle (any RL algorithm can train on it)."""

    def __init__(self, env: gym.Env, oracle: Oracle, adapter: Adapter, alpha: float, scale: float):
        super().__init__(env)
        _check(alpha, scale)
        self.oracle, self.adapter, self.alpha, self.scale = oracle, adapter, alpha, scale

    def step(self, action):
        probs = self.oracle.query(self.adapter(self.env.unwrapped, action)) if self.alpha else None
        obs, r_rl, terminated, truncated, info = self.env.step(action)
        r_prime = sum(p * self.oracle.labels[k] for k, p in probs.items()) if probs else 0.0
        info = {**info, "r_rl": float(r_rl), "r_dio": r_prime / self.scale}
        if probs is not None:
            info["dio_p"] = probs
        return obs, translate(r_rl, r_prime, self.alpha, self.scale), terminated, truncated, info


class VecDIOReward(VecEnvWrapper):
    """Shape a vectorised environment's rewards with one batched oracle call per step.

    The adapter needs each environment's state before it steps, so the wrapped VecEnv must keep
    its environments in this process (a ``DummyVecEnv``, possibly under other wrappers).
    """

    def __init__(self, venv: VecEnv, oracle: Oracle, adapter: Adapter, alpha: float, scale: float):
        super().__init__(venv)
        _check(alpha, scale)
        self.oracle, self.adapter, self.alpha, self.scale = oracle, adapter, alpha, scale
        inner = venv
        while not isinstance(inner, DummyVecEnv):
            if not isinstance(inner, VecEnvWrapper):
                raise DioError("VecDIOReward needs a DummyVecEnv (the adapter reads env state)")
            inner = inner.venv
        self._envs = [e.unwrapped for e in inner.envs]
        self._labels = list(oracle.labels)
        self._indicators = oracle.indicators
        self._probs: np.ndarray | None = None

    def step_async(self, actions: np.ndarray) -> None:
        if self.alpha:
            facts = [self.adapter(env, a) for env, a in zip(self._envs, actions)]
            self._probs = self.oracle.query_batch(facts)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, r_rl, dones, infos = self.venv.step_wait()
        if self._probs is not None:
            r_prime = self._probs @ self._indicators
        else:
            r_prime = np.zeros_like(r_rl, dtype=np.float64)
        for i, info in enumerate(infos):
            info["r_rl"] = float(r_rl[i])
            info["r_dio"] = float(r_prime[i] / self.scale)
            if self._probs is not None:
                info["dio_p"] = dict(zip(self._labels, self._probs[i].tolist()))
        shaped = translate(r_rl.astype(np.float64), r_prime, self.alpha, self.scale)
        self._probs = None
        return obs, shaped.astype(np.float32), dones, infos

    def reset(self):
        return self.venv.reset()
