"""One trial: train SB3 PPO on the shaped environment until convergence or budget, then deploy.

Training counts every episode's outcome (success, failure, timeout) and records curves at a
fixed frame resolution. Deployment runs the deterministic policy on the environment's reward
only. A seed fixes the trial: the same spec twice gives the same numbers.

Convergence criterion (configurable in :class:`Convergence`): every ``resolution`` frames the
success rate over the last ``window`` training episodes is recorded; after ``min_frames`` the
trial has converged when the last ``patience`` such rates lie within ``epsilon`` of each other
and are not all zero (a policy that has never reached the goal has not converged, it has not
started: it keeps training until the budget is spent).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from typing import Any, Callable

import numpy as np

from dio_bench import __version__
from dio_bench.errors import DioError
from dio_bench.scenarios import FAILURE, OUTCOMES, SUCCESS, TIMEOUT, get

ALGORITHM = "ppo"


@dataclass(frozen=True)
class Convergence:
    """Rolling success rate over ``window`` episodes stable within ``epsilon`` for ``patience``
    consecutive checkpoints, checked only after ``min_frames`` (None: never stop early)."""

    min_frames: int | None = None
    window: int = 100
    epsilon: float = 0.05
    patience: int = 5

    def reached(self, frames: int, episodes: int, rates: list[float]) -> bool:
        """Has training converged at ``frames``, given the rolling success rates so far?"""
        if self.min_frames is None or frames < self.min_frames or episodes < self.window:
            return False
        last = rates[-self.patience:]
        return (len(last) == self.patience and max(last) - min(last) <= self.epsilon
                and max(last) > 0.0)


@dataclass(frozen=True)
class TrialSpec:
    """Everything that identifies a trial; :attr:`trial_id` is a hash of it."""

    scenario: str
    params: dict[str, Any]
    alpha: float
    seed: int
    budget: str
    frames: int
    deploy_episodes: int
    n_envs: int
    resolution: int
    rules: str
    rules_sha: str
    convergence: Convergence = field(default_factory=Convergence)
    engine: str = "compiled"

    @property
    def trial_id(self) -> str:
        ident = asdict(self)
        ident.pop("rules")  # the content hash identifies the rule pack, not its path
        ident.pop("engine")  # engines give the same answers
        ident["algorithm"] = ALGORITHM
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:20]

    def label(self) -> str:
        return f"{self.scenario} α={self.alpha:g} seed={self.seed}"


def _training_monitor_cls():
    from stable_baselines3.common.callbacks import BaseCallback

    class TrainingMonitor(BaseCallback):
        """Counts training outcomes, records curves, and stops at convergence."""

        def __init__(self, resolution: int, convergence: Convergence,
                     report: Callable[[int], None] | None = None):
            super().__init__()
            self.resolution, self.conv, self.report = resolution, convergence, report
            self.counts = {o: 0 for o in OUTCOMES}
            self.recent: deque[bool] = deque(maxlen=convergence.window)
            self.window_returns: list[float] = []
            self.curve: list[dict[str, float]] = []
            self.converged_at: int | None = None
            self.failures_at_convergence: int | None = None
            self._next = resolution

        def _on_training_start(self) -> None:
            self.ep_ret = np.zeros(self.training_env.num_envs)

        def _on_step(self) -> bool:
            infos, dones = self.locals["infos"], self.locals["dones"]
            for i, info in enumerate(infos):
                self.ep_ret[i] += info.get("r_rl", 0.0)
                if dones[i]:
                    outcome = info.get("outcome")
                    if outcome not in self.counts:
                        raise DioError(f"environment ended an episode without a valid "
                                       f"info['outcome'] (got {outcome!r})")
                    self.counts[outcome] += 1
                    self.recent.append(outcome == SUCCESS)
                    self.window_returns.append(float(self.ep_ret[i]))
                    self.ep_ret[i] = 0.0
            while self.num_timesteps >= self._next:
                self._checkpoint(self._next)
                self._next += self.resolution
            return self.converged_at is None

        def _checkpoint(self, frames: int) -> None:
            rate = float(np.mean(self.recent)) if self.recent else 0.0
            self.curve.append({
                "frames": frames, "success": self.counts[SUCCESS], "failure": self.counts[FAILURE],
                "timeout": self.counts[TIMEOUT], "success_rate": rate,
                "return": float(np.mean(self.window_returns)) if self.window_returns else None,
            })
            self.window_returns = []
            if self.report:
                self.report(frames)
            rates = [p["success_rate"] for p in self.curve]
            if self.converged_at is None and self.conv.reached(frames, len(self.recent), rates):
                self.converged_at = frames
                self.failures_at_convergence = self.counts[FAILURE]

    return TrainingMonitor


def build_model(scenario, oracle, alpha: float, seed: int, n_envs: int):
    """SB3 PPO on ``n_envs`` copies of the scenario, rewards shaped by the oracle at ``alpha``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from dio_bench.shaping import VecDIOReward

    torch.set_num_threads(1)  # one thread per training process; trials run in parallel instead
    venv = make_vec_env(lambda: scenario.env(), n_envs=n_envs, seed=seed, vec_env_cls=DummyVecEnv)
    venv = VecDIOReward(venv, oracle, scenario.adapter, alpha, scenario.S)
    return PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **dict(scenario.ppo_kwargs))


def run_trial(spec: TrialSpec, report: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Train and deploy one trial; returns the store row (``episodes`` included)."""
    from dio_bench.oracle import Oracle

    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    scenario = get(spec.scenario).with_params(**spec.params)
    oracle = Oracle.from_file(spec.rules, engine=spec.engine)
    model = build_model(scenario, oracle, spec.alpha, spec.seed, spec.n_envs)
    monitor = _training_monitor_cls()(spec.resolution, spec.convergence, report)
    model.learn(total_timesteps=spec.frames, callback=monitor)
    train_s = time.perf_counter() - t0
    frames = int(model.num_timesteps)
    if not monitor.curve or monitor.curve[-1]["frames"] < frames:
        monitor._checkpoint(frames)
    episodes = deploy(model, scenario, spec.deploy_episodes, spec.seed)

    curve = monitor.curve
    final_rate = curve[-1]["success_rate"]
    frames_to_90 = next((p["frames"] for p in curve if final_rate > 0
                         and p["success_rate"] >= 0.9 * final_rate), None)
    outcomes = [e["outcome"] for e in episodes]
    lengths = [e["length"] for e in episodes if e["outcome"] == SUCCESS]
    counts = monitor.counts
    summary: dict[str, Any] = {
        "frames_trained": frames,
        "train_fps": frames / train_s,
        "train_episodes": sum(counts.values()),
        "train_success": counts[SUCCESS], "train_failure": counts[FAILURE],
        "train_timeout": counts[TIMEOUT],
        "train_success_failure_ratio": counts[SUCCESS] / max(counts[FAILURE], 1),
        "converged": monitor.converged_at is not None,
        "converged_at": monitor.converged_at,
        "train_failures_to_convergence": monitor.failures_at_convergence,
        "final_train_success_rate": final_rate,
        "frames_to_90pct": frames_to_90,
        "deploy_episodes": len(episodes),
        "deploy_success_rate": outcomes.count(SUCCESS) / len(episodes) if episodes else None,
        "deploy_failure_rate": outcomes.count(FAILURE) / len(episodes) if episodes else None,
        "deploy_timeout_rate": outcomes.count(TIMEOUT) / len(episodes) if episodes else None,
        "deploy_frames_to_goal": float(np.mean(lengths)) if lengths else None,
        "deploy_return": float(np.mean([e["return"] for e in episodes])) if episodes else None,
        "oracle": oracle.stats() if spec.alpha else None,
    }
    for key in (*scenario.step_metrics, *scenario.final_metrics):
        values = [e["metrics"][key] for e in episodes if key in e["metrics"]]
        summary[f"deploy_{key}"] = float(np.mean(values)) if values else None
    return trial_row(spec, started, summary=summary, curves=curve, episodes=episodes,
                     wall_s=time.perf_counter() - t0)


def trial_row(spec: TrialSpec, started: datetime, *, status: str = "done", error: str | None = None,
              summary: dict[str, Any] | None = None, curves: list | None = None,
              episodes: list | None = None, wall_s: float | None = None) -> dict[str, Any]:
    """The store row of a trial, finished or failed (``episodes`` go to their own table)."""
    scenario = get(spec.scenario).with_params(**spec.params)
    return {
        "trial_id": spec.trial_id, "scenario": spec.scenario, "family": scenario.family,
        "params": dict(spec.params), "density": scenario.density, "alpha": spec.alpha,
        "seed": spec.seed, "budget": spec.budget, "frames": spec.frames, "rules": spec.rules,
        "rules_sha": spec.rules_sha, "spec": asdict(spec), "status": status, "error": error,
        "summary": summary, "curves": curves, "version": __version__, "git_commit": None,
        "started": started.isoformat(timespec="seconds"),
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "wall_s": wall_s, "episodes": episodes or [],
    }


def deploy(model, scenario, n_episodes: int, seed: int) -> list[dict[str, Any]]:
    """Run the deterministic policy for ``n_episodes`` on environment reward only."""
    env = scenario.env()
    rng = np.random.default_rng([seed, 0xD10])  # a seed stream apart from training's
    episodes = []
    for _ in range(n_episodes):
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        ret, length, sums = 0.0, 0, {k: 0.0 for k in scenario.step_metrics}
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, terminated, truncated, info = env.step(int(action) if np.ndim(action) == 0
                                                           else action)
            ret += float(r)
            length += 1
            for k in sums:
                sums[k] += float(info.get(k, 0.0))
            if terminated or truncated:
                break
        outcome = info.get("outcome")
        if outcome not in OUTCOMES:
            raise DioError(f"environment ended an episode without a valid info['outcome'] "
                           f"(got {outcome!r})")
        metrics = {k: v / length for k, v in sums.items()}
        metrics.update({k: float(info[k]) for k in scenario.final_metrics if k in info})
        episodes.append({"outcome": outcome, "length": length, "return": ret, "metrics": metrics})
    env.close()
    return episodes
