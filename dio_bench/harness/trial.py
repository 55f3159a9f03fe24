"""One trial: train a learner on the method's shaped environment for exactly the budget's
frames, then deploy the policy on the environment's reward. A seed fixes the trial: the same
spec twice on the same CPU kernels (:func:`~dio_bench.harness.spec.cpu_kernels`) gives the
same numbers, and seed k of every arm sees the same environment seeds (training: ``seed + i``
for copy i; deployment: :func:`~dio_bench.harness.deploy.episode_seeds`).

The pieces live apart: identity in :mod:`.spec`, the training callback in :mod:`.monitor`,
deployment in :mod:`.deploy`, the figures in :mod:`.summary`; this module composes them.
"""

from __future__ import annotations

import io
import json
import time
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from dio_bench import __version__, algorithms, methods
from dio_bench.harness.deploy import deploy
from dio_bench.harness.monitor import RewardLogger, TrainingMonitor
from dio_bench.harness.spec import TrialSpec, cpu_kernels
from dio_bench.harness.summary import summarize
from dio_bench.knowledge import Degradation
from dio_bench.scenarios import Scenario, setting


def make_vec(scenario: Scenario, n_envs: int, seed: int):
    """``n_envs`` seeded copies of the scenario in one process (the adapter reads them), or
    the scenario's own vectorisation (one agent per slot, for multi-agent scenarios); every
    step's infos carry ``info["cost"]``."""
    from dio_bench.costs import VecCostInfo, cost_function

    if scenario.make_vec is not None:
        venv = scenario.make_vec(scenario, n_envs, seed)
    else:
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import DummyVecEnv

        venv = make_vec_env(lambda: scenario.env(), n_envs=n_envs, seed=seed,
                            vec_env_cls=scenario.vec_env_cls or DummyVecEnv)
    # every slot's info["cost"]: its realised undesirable labels (dio_bench/costs.py)
    return VecCostInfo(venv, cost_function(scenario))


def build_model(spec: TrialSpec, scenario: Scenario):
    """The learner of a trial on its method's training environment."""
    import torch

    torch.set_num_threads(1)  # one thread per training process; trials run in parallel instead
    venv = make_vec(scenario, int(spec.hyperparams.get("n_envs", 1)), spec.seed)
    method = methods.get(spec.method)
    masked = method.masking and algorithms.get(spec.algo).masked_target is not None
    ctx = methods.Context(scenario=scenario, rules=Path(spec.rules) if spec.rules else None,
                          alpha=spec.alpha, gamma=float(spec.hyperparams.get("gamma", 0.99)),
                          tau=spec.tau, trusted=spec.trusted_rules, masked=masked,
                          knowledge=Degradation.of_record(spec.knowledge), seed=spec.seed)
    from dio_bench.shaping import perceived

    venv = perceived(venv, ctx.adapter)  # a delayed sensor is told each state reached
    venv = method.wrap(venv, ctx)
    model = algorithms.build(spec.algo, venv, spec.hyperparams, spec.seed, masked=masked,
                             variant=method.learner, **method.learner_settings())
    method.attach(model, venv)
    return model


def run_trial(spec: TrialSpec, report: Callable[[int], None] | None = None,
              tensorboard: str | None = None) -> dict[str, Any]:
    """Train and deploy one trial; returns its store row (``episodes`` included).

    ``tensorboard``: a directory for SB3's TensorBoard logger (one run per trial, named by
    its label and id); logging reads the training, it never changes it.
    """
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    scenario = setting(spec.scenario, spec.params)
    model = build_model(spec, scenario)
    monitor = TrainingMonitor(spec.checkpoints(), report)
    if tensorboard is None:
        model.learn(total_timesteps=spec.frames, callback=monitor)
    else:
        from stable_baselines3.common.callbacks import CallbackList

        model.tensorboard_log = str(tensorboard)
        name = f"{spec.label().replace(' ', '_')}_{spec.trial_id[:8]}"
        model.learn(total_timesteps=spec.frames, callback=CallbackList([monitor, RewardLogger()]),
                    tb_log_name=name)
    train_s = time.perf_counter() - t0
    episodes = deploy(model, scenario, spec.deploy_episodes, spec.seed)
    optimal = scenario.optimal_length(scenario.params) if scenario.optimal_length else None
    summary = summarize(monitor.curve, episodes, optimal, scenario.step_metrics,
                        scenario.final_metrics)
    summary["train_fps"] = summary["frames_trained"] / train_s
    summary["train_cost"] = monitor.cost
    summary["train_cost_rate"] = monitor.cost / max(summary["frames_trained"], 1)
    summary["train_episode_cost"] = monitor.cost / max(summary["train_episodes"], 1)
    summary.update(methods.get(spec.method).summary(model))
    summary["cpu"] = cpu_kernels()  # provenance: the numbers are exact only on these kernels
    if monitor.interventions is not None:
        summary["train_shield_rate"] = monitor.interventions / max(monitor.steps, 1)
    if scenario.deploy is None:  # a scenario with its own deployment has only that one
        for name, choose in methods.get(spec.method).deployments(model).items():
            more = summarize(monitor.curve, deploy(model, scenario, spec.deploy_episodes,
                                                   spec.seed, choose), optimal)
            summary.update({f"deploy_{name}_{k[len('deploy_'):]}": v for k, v in more.items()
                            if k.startswith("deploy_") and k != "deploy_episodes"})
    oracle = _oracle_of(model.get_env()) if methods.get(spec.method).queries_oracle else None
    summary["oracle"] = oracle.stats() if oracle is not None else None
    if spec.knowledge:  # the degraded pack's measured quality, as `dio-bench check` has it
        from dio_bench.knowledge import label, quality

        summary.update(quality(spec.scenario, json.dumps(spec.params, sort_keys=True),
                               spec.rules, label(spec.knowledge), spec.trusted_rules))
    row = trial_row(spec, started, summary=summary, curves=monitor.curve, episodes=episodes,
                    wall_s=time.perf_counter() - t0, scenario=scenario)
    row["model"] = model_bytes(model)
    return row


def _oracle_of(venv):
    """The oracle a method's wrappers query (a shaper's own, or its shield's), if any."""
    while venv is not None:
        for holder in (venv, getattr(venv, "shield", None)):
            oracle = getattr(holder, "oracle", None)
            if oracle is not None:
                return oracle
        venv = getattr(venv, "venv", None)
    return None


def model_bytes(model) -> bytes:
    """The trained model in SB3's zip format (the driver keeps it beside the store)."""
    buf = io.BytesIO()
    model.save(buf)
    return buf.getvalue()


def trial_row(spec: TrialSpec, started: datetime, *, status: str = "done", error: str | None = None,
              summary: dict[str, Any] | None = None, curves: list | None = None,
              episodes: list | None = None, wall_s: float | None = None,
              scenario: Scenario | None = None) -> dict[str, Any]:
    """The store row of a trial, finished or failed (``episodes`` go to their own table).
    ``scenario``: the trial's scenario at its parameters, where the caller has it (a spec
    names its scenario only: specs cross process boundaries, scenarios hold code)."""
    scenario = scenario or setting(spec.scenario, spec.params)
    return {
        "trial_id": spec.trial_id, "scenario": spec.scenario, "family": scenario.family,
        "params": dict(spec.params), "density": scenario.density, "method": spec.method,
        "algo": spec.algo, "alpha": spec.alpha, "beta": spec.beta, "seed": spec.seed,
        "budget": spec.budget, "frames": spec.frames, "rules": spec.rules or "",
        "rules_sha": spec.rules_sha, "spec": asdict(spec), "status": status, "error": error,
        "summary": summary, "curves": curves, "version": __version__, "git_commit": None,
        "started": started.isoformat(timespec="seconds"),
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "wall_s": wall_s, "episodes": episodes or [],
    }
