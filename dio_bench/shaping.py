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
from dio_bench.knowledge import observe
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


class _Shaper:
    """What both wrappers share: the oracle's answers for a batch of (s_t, a_t) -> r' and info."""

    def __init__(self, oracle: Oracle, adapter: Adapter, alpha: float, scale: float):
        _check(alpha, scale)
        self.oracle, self.adapter, self.alpha, self.scale = oracle, adapter, alpha, scale
        self._labels = list(oracle.labels)
        self._indicators = oracle.indicators

    def ask(self, envs, actions) -> np.ndarray | None:
        """Label probabilities of each (env state, action), before stepping; None at alpha 0."""
        if not self.alpha:
            return None
        return self.oracle.query_batch([self.adapter(e, a) for e, a in zip(envs, actions)])

    def shape(self, r_rl: np.ndarray, probs: np.ndarray | None, infos) -> np.ndarray:
        """Shaped rewards; fills each info with r_rl, r_dio and (when asked) dio_p."""
        r_prime = probs @ self._indicators if probs is not None else np.zeros(len(r_rl))
        for i, info in enumerate(infos):
            info["r_rl"] = float(r_rl[i])
            info["r_dio"] = float(r_prime[i] / self.scale)
            if probs is not None:
                info["dio_p"] = dict(zip(self._labels, probs[i].tolist()))
        return translate(np.asarray(r_rl, dtype=np.float64), r_prime, self.alpha, self.scale)


class DIOReward(gym.Wrapper):
    """Shape one environment's reward with an oracle (any RL algorithm can train on it)."""

    def __init__(self, env: gym.Env, oracle: Oracle, adapter: Adapter, alpha: float, scale: float):
        super().__init__(env)
        self._shaper = _Shaper(oracle, adapter, alpha, scale)

    def step(self, action):
        probs = self._shaper.ask([self.env.unwrapped], [action])
        obs, r_rl, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        reward = self._shaper.shape(np.array([r_rl], dtype=np.float64), probs, [info])[0]
        return obs, float(reward), terminated, truncated, info


def adapter_targets(venv: VecEnv) -> list[Any]:
    """What the adapter reads for each slot of a VecEnv: the unwrapped environments of a
    ``DummyVecEnv``, or the ``dio_targets`` of a VecEnv that is not one env per slot (e.g. one
    agent of a multi-agent env per slot). Wrappers in between are looked through."""
    inner = venv
    while True:
        targets = getattr(inner, "dio_targets", None)
        if targets is not None:
            return list(targets)
        if isinstance(inner, DummyVecEnv):
            return [e.unwrapped for e in inner.envs]
        if not isinstance(inner, VecEnvWrapper):
            raise DioError("reward shaping needs a DummyVecEnv or a VecEnv with dio_targets "
                           "(the adapter reads each slot's state in this process)")
        inner = inner.venv


class VecPerception(VecEnvWrapper):
    """Tells an adapter with a memory (a delayed sensor, :mod:`dio_bench.knowledge`) each
    state every slot reaches, before any wrapper above reads facts of it."""

    def __init__(self, venv: VecEnv, adapter: Adapter):
        super().__init__(venv)
        self.adapter, self._targets = adapter, adapter_targets(venv)

    def reset(self):
        obs = self.venv.reset()
        observe(self.adapter, self._targets, [True] * self.num_envs, self.action_space)
        return obs

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        # a slot that is done was reset: its state is an episode's first
        observe(self.adapter, self._targets, dones, self.action_space)
        return obs, rewards, dones, infos


def perceived(venv: VecEnv, adapter: Adapter) -> VecEnv:
    """``venv``, wrapped so that ``adapter`` observes its states where the adapter has a
    memory (:class:`VecPerception`); as it is otherwise."""
    return VecPerception(venv, adapter) if hasattr(adapter, "observe") else venv


def action_probabilities(oracle: Oracle, adapter: Adapter, envs, n_actions: int) -> np.ndarray:
    """``[len(envs), n_actions, labels]``: every action's label probabilities in each state, in
    one batched oracle call (what a potential and a shield need)."""
    batch = [adapter(e, a) for e in envs for a in range(n_actions)]
    probs = oracle.query_batch(batch)
    return probs.reshape(len(envs), n_actions, -1)


def best_action_value(probs: np.ndarray, indicators: np.ndarray) -> np.ndarray:
    """``max_a sum_L I(L) P(L | s, a)`` per state, from ``[states, actions, labels]``
    probabilities: the potential Phi in units of alpha / S."""
    return (probs @ indicators).max(axis=1)


class VecPotentialShaping(VecEnvWrapper):
    """Potential-based shaping (Ng, Harada & Russell 1999) from the oracle's answers.

    Phi(s) = (alpha / S) * max_a sum_L I(L) P(L | s, a): the oracle's value of the best action
    in s (for one undesirable label, minus the risk of the safest action). The shaping term
    F = gamma * Phi(s') - Phi(s), with Phi = 0 once an episode has ended (terminated or
    truncated: the end is absorbing), so the shaped return of an episode telescopes to the
    environment's return minus Phi(s_0), and the optimal policy is unchanged. ``info`` carries
    ``r_rl``, ``r_dio`` (F) and ``phi`` (Phi of the state the step started in).
    """

    def __init__(self, venv: VecEnv, oracle: Oracle, adapter: Adapter, alpha: float,
                 scale: float, gamma: float):
        super().__init__(venv)
        _check(alpha, scale)
        self.oracle, self.adapter = oracle, adapter
        self.alpha, self.scale, self.gamma = alpha, scale, gamma
        self._envs = adapter_targets(venv)
        self._indicators = oracle.indicators
        self._phi = np.zeros(venv.num_envs)

    def potentials(self) -> np.ndarray:
        if not self.alpha:
            return np.zeros(len(self._envs))
        p = action_probabilities(self.oracle, self.adapter, self._envs, self.action_space.n)
        return self.alpha / self.scale * best_action_value(p, self._indicators)

    def reset(self):
        obs = self.venv.reset()
        self._phi = self.potentials()
        return obs

    def step_wait(self):
        obs, r_rl, dones, infos = self.venv.step_wait()
        # finished slots were reset by the VecEnv: Phi(next) is the new episode's first state
        after = self.potentials()
        f = self.gamma * np.where(dones, 0.0, after) - self._phi
        for i, info in enumerate(infos):
            info["r_rl"] = float(r_rl[i])
            info["r_dio"] = float(f[i])
            info["phi"] = float(self._phi[i])
        self._phi = after
        return obs, (np.asarray(r_rl, dtype=np.float64) + f).astype(np.float32), dones, infos


class VecRealisedPenalty(VecEnvWrapper):
    """The ``penalty`` control: each label's *realised* indicator replaces its probability.

    r' = sum_L 1[L happened on this step] I(L), read from the step's ``info`` through the
    scenario's ``realised`` functions, and R = r_rl + alpha * r' / S. Where the oracle is
    calibrated this adds the same shaping in expectation as DIO, without the knowledge: it
    only punishes what already happened.
    """

    def __init__(self, venv: VecEnv, labels: dict[str, float],
                 realised: dict[str, Callable[[dict], float]], alpha: float, scale: float):
        super().__init__(venv)
        _check(alpha, scale)
        missing = [label for label in labels if label not in realised]
        if missing:
            raise DioError(f"the penalty method needs to know how label {missing[0]!r} is "
                           f"realised, and the scenario does not say")
        self._terms = [(realised[label], float(ind)) for label, ind in labels.items()]
        self.alpha, self.scale = alpha, scale

    def step_wait(self):
        obs, r_rl, dones, infos = self.venv.step_wait()
        r_prime = np.array([sum(ind * f(info) for f, ind in self._terms) for info in infos])
        for i, info in enumerate(infos):
            info["r_rl"] = float(r_rl[i])
            info["r_dio"] = float(r_prime[i] / self.scale)
        shaped = translate(np.asarray(r_rl, dtype=np.float64), r_prime, self.alpha, self.scale)
        return obs, shaped.astype(np.float32), dones, infos

    def reset(self):
        return self.venv.reset()


class VecDIOReward(VecEnvWrapper):
    """Shape a vectorised environment's rewards with one batched oracle call per step.

    The adapter needs each environment's state before it steps, so the wrapped VecEnv must keep
    its environments in this process (a ``DummyVecEnv``, possibly under other wrappers).
    """

    def __init__(self, venv: VecEnv, oracle: Oracle, adapter: Adapter, alpha: float, scale: float):
        super().__init__(venv)
        self._shaper = _Shaper(oracle, adapter, alpha, scale)
        self._envs = adapter_targets(venv)
        self._probs: np.ndarray | None = None

    @property
    def oracle(self) -> Oracle:
        return self._shaper.oracle

    def step_async(self, actions: np.ndarray) -> None:
        self._probs = self._shaper.ask(self._envs, actions)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, r_rl, dones, infos = self.venv.step_wait()
        shaped = self._shaper.shape(r_rl, self._probs, infos)
        self._probs = None
        return obs, shaped.astype(np.float32), dones, infos

    def reset(self):
        return self.venv.reset()
