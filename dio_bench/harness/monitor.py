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
        self.curve: list[dict[str, float | None]] = []
        self._returns: list[float] = []
        self._next = 0

    def _on_training_start(self) -> None:
        self.ep_ret = np.zeros(self.training_env.num_envs)

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        self.ep_ret += [info.get("r_rl", 0.0) for info in infos]
        self.steps += len(infos)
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
