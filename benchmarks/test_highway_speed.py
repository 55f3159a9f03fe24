"""Env steps/s of the highway fast path against highway-env's own classes (issue 49), side by
side in one run: a trial's 4 copies (HighwayVecEnv, frames batched), one fast copy, and one
copy of highway-env's ``HighwayEnvFast``, random actions, resets included. Measures only; the
golden rollouts that keep the episodes equal are tests/test_highway_fast.py."""

from __future__ import annotations

import time

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from dio_bench.envs.highway import HighwayVecEnv, make_highway

#: env steps per measurement (the reference is ~15x slower: a tenth of them)
STEPS = 1_200


def _rate(venv, steps: int) -> float:
    rng = np.random.default_rng(0)
    venv.reset()
    t0 = time.perf_counter()
    for _ in range(max(1, steps // venv.num_envs)):
        venv.step(rng.integers(0, 5, size=venv.num_envs))
    return (steps // venv.num_envs) * venv.num_envs / (time.perf_counter() - t0)


@pytest.mark.parametrize("density", [0.5, 1.0, 1.5])
def test_highway_env_speed(benchmark, density):
    def measure() -> dict[str, float]:
        batched = make_vec_env(lambda: make_highway(density=density), n_envs=4, seed=0,
                               vec_env_cls=HighwayVecEnv)
        one = make_vec_env(lambda: make_highway(density=density), n_envs=1, seed=0,
                           vec_env_cls=DummyVecEnv)
        ref = make_vec_env(lambda: make_highway(density=density, fast=False), n_envs=1,
                           seed=0, vec_env_cls=DummyVecEnv)
        out = {"fast x4 steps/s": _rate(batched, STEPS), "fast x1 steps/s": _rate(one, STEPS),
               "highway-env x1 steps/s": _rate(ref, STEPS // 10)}
        for venv in (batched, one, ref):
            venv.close()
        return out

    figures = benchmark.pedantic(measure, rounds=1, iterations=1)
    figures["fast x4 / highway-env"] = (figures["fast x4 steps/s"]
                                        / figures["highway-env x1 steps/s"])
    benchmark.extra_info.update({k: round(v, 2) for k, v in figures.items()})
    print(f"\ndensity {density}: " + ", ".join(f"{k}: {v:,.1f}" for k, v in figures.items()))
