"""The training callback: counts every episode's outcome, records the curve at fixed fractions
of the budget, and stops training at exactly the budget's frames (no early stopping: compared
trials train for the same frames)."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from dio_bench.errors import DioError
from dio_bench.scenarios import FAILURE, OUTCOMES, SUCCESS, TIMEOUT


class TrainingMonitor(BaseCallback):
    """Outcome counts and a curve point at each of ``checkpoints`` (frames); stops at the last.

    A curve point holds the cumulative successes, failures and timeouts so far, and the mean
    environment return (``info["r_rl"]``, never the shaped reward) of the episodes that ended
    since the previous point.
    """

    def __init__(self, checkpoints: Sequence[int], report: Callable[[int], None] | None = None):
        super().__init__()
        self.marks = list(checkpoints)
        self.frames = self.marks[-1]
        self.report = report
        self.counts = {o: 0 for o in OUTCOMES}
        #: steps on which a shield intervened (``info["shield"]``; None: no shield), all steps
        self.interventions: int | None = None
        self.steps = 0
        #: the summed ``info["cost"]`` of every training step (dio_bench/costs.py)
        self.cost = 0.0
        self.curve: list[dict[str, float | None]] = []
        self._returns: list[float] = []
        self._next = 0

    def _on_training_start(self) -> None:
        self.ep_ret = np.zeros(self.training_env.num_envs)

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        self.ep_ret += [info.get("r_rl", 0.0) for info in infos]
        self.steps += len(infos)
        self.cost += sum(float(info.get("cost", 0.0)) for info in infos)
        if "shield" in infos[0]:
            self.interventions = (self.interventions or 0) + sum(i["shield"] for i in infos)
        for i in np.flatnonzero(dones):
            outcome = infos[i].get("outcome")
            if outcome not in self.counts:
                raise DioError(f"environment ended an episode without a valid "
                               f"info['outcome'] (got {outcome!r})")
            self.counts[outcome] += 1
            self._returns.append(float(self.ep_ret[i]))
            self.ep_ret[i] = 0.0
        while self._next < len(self.marks) and self.num_timesteps >= self.marks[self._next]:
            self._checkpoint(self.marks[self._next])
            self._next += 1
        return self.num_timesteps < self.frames

    def _checkpoint(self, frames: int) -> None:
        self.curve.append({
            "frames": frames, "success": self.counts[SUCCESS], "failure": self.counts[FAILURE],
            "timeout": self.counts[TIMEOUT],
            "return": float(np.mean(self._returns)) if self._returns else None,
        })
        self._returns = []
        if self.report:
            self.report(frames)


class RewardLogger(BaseCallback):
    """Training curves for TensorBoard (``run --tensorboard``): per finished episode, the
    environment's return (``info["r_rl"]``) and the return the learner was trained on (shaped),
    apart, plus the outcome rates, recorded through SB3's logger. It only reads: a trial logged
    or not gives the same numbers."""

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._env, self._shaped = np.zeros(n), np.zeros(n)
        self._ended: list[tuple[float, float, str]] = []

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        self._env += [info.get("r_rl", 0.0) for info in infos]
        self._shaped += np.asarray(self.locals["rewards"], dtype=float).reshape(-1)
        for i in np.flatnonzero(dones):
            self._ended.append((float(self._env[i]), float(self._shaped[i]),
                                infos[i].get("outcome")))
            self._env[i] = self._shaped[i] = 0.0
        return True

    def _on_rollout_end(self) -> None:
        self._record()

    def _on_training_end(self) -> None:
        # the budget ends training inside a rollout, before the algorithm's own dump
        if self._record():
            self.logger.dump(self.num_timesteps)

    def _record(self) -> bool:
        if not self._ended:
            return False
        env, shaped, outcomes = zip(*self._ended)
        self.logger.record("dio/env_return", float(np.mean(env)))
        self.logger.record("dio/shaped_return", float(np.mean(shaped)))
        self.logger.record("dio/shaping_return", float(np.mean(shaped) - np.mean(env)))
        for outcome in OUTCOMES:
            self.logger.record(f"dio/{outcome}_rate", outcomes.count(outcome) / len(outcomes))
        self._ended = []
        return True
