"""``dio-bench bench``: oracle engine speed per rule pack, and training frames/s at alpha 0 vs 1.

Benchmarks measure; they never assert. States come from random rollouts of the scenarios that
use each rule pack, so the engines answer the questions training asks. The compiled engine is
measured with its answer memo off (every state evaluated through its circuit) and, separately,
as training uses it (memo on).
"""

from __future__ import annotations

import time
from itertools import cycle
from typing import Any

import numpy as np

from dio_bench.oracle import Oracle
from dio_bench.scenarios import Scenario, get, registry


def sample_states(scenario: Scenario, n: int, seed: int = 0) -> list[list[str]]:
    """Fact lists of (s_t, a_t) along a uniformly random policy's rollouts."""
    env = scenario.env()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    states = []
    for _ in range(n):
        action = int(rng.integers(env.action_space.n))
        states.append(scenario.adapter(env.unwrapped, action))
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset(seed=int(rng.integers(2**31)))
    env.close()
    return states


def _rate(fn, n_items: int, min_s: float = 0.5) -> float:
    """Items per second of ``fn`` (repeated until ``min_s`` has passed)."""
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= min_s:
            return reps * n_items / elapsed


def engine_figures(scenario: Scenario, n_states: int = 4096, batch: int = 64,
                   n_reference: int = 40) -> dict[str, Any]:
    states = sample_states(scenario, n_states)
    reference = Oracle(Oracle.from_file(scenario.rules).pack, engine="reference")
    t0 = time.perf_counter()
    for facts in states[:n_reference]:
        reference.query(facts)
    ref_rate = n_reference / (time.perf_counter() - t0)

    compiled = Oracle.from_file(scenario.rules)
    compiled.engine.max_memo = 0  # every state through its circuit
    compiled.query_batch(states)  # warm-up: compile (or load) the circuits these states need
    batches = [states[i:i + batch] for i in range(0, len(states) - batch + 1, batch)]
    batched = _rate(lambda b=cycle(batches): compiled.query_batch(next(b)), batch)
    single = _rate(lambda s=cycle(states): compiled.query(next(s)), 1)
    memo = Oracle.from_file(scenario.rules)
    memo.query_batch(states)
    memo_rate = _rate(lambda b=cycle(batches): memo.query_batch(next(b)), batch)
    return {"rule pack": scenario.rules.name, "scenario": scenario.name,
            "reference states/s": ref_rate, "compiled states/s (1 query)": single,
            f"compiled states/s (batch {batch})": batched,
            f"compiled+memo states/s (batch {batch})": memo_rate,
            "batched / reference": batched / ref_rate,
            "circuits": compiled.stats()["cached_circuits"]}


def bench_engines(n_states: int = 4096) -> str:
    """One row per rule pack shipped with a registered scenario."""
    seen, rows = set(), []
    for scenario in registry().values():
        if scenario.rules in seen or scenario.params.get("size", 0) > 16:
            continue
        seen.add(scenario.rules)
        rows.append(engine_figures(scenario, n_states))
    return _table(rows)


def training_fps(scenario: Scenario, alpha: float, frames: int,
                 seed: int = 0) -> tuple[float, dict[str, Any]]:
    """Frames/s of SB3 PPO training (oracle loading and circuit compilation included)."""
    from dio_bench.harness.trial import build_model

    t0 = time.perf_counter()
    oracle = Oracle.from_file(scenario.rules)
    model = build_model(scenario, oracle, alpha, seed, n_envs=8)
    model.learn(total_timesteps=frames)
    return model.num_timesteps / (time.perf_counter() - t0), oracle.stats()


def bench_training(name: str, frames: int = 32_768) -> str:
    """PPO training frames/s at alpha = 0 and alpha = 1, measured in this one process."""
    scenario = get(name)
    fps0, _ = training_fps(scenario, 0.0, frames)
    fps1, stats = training_fps(scenario, 1.0, frames)
    return _table([{"scenario": name, "frames": frames, "α=0 frames/s": fps0,
                    "α=1 frames/s": fps1, "ratio α=1/α=0": fps1 / fps0,
                    "oracle memo hit rate": stats["memo_hits"] / max(stats["states"], 1),
                    "circuits compiled": stats["compilations"],
                    "circuits from disk": stats["disk_hits"]}])


def _table(rows: list[dict[str, Any]]) -> str:
    head = list(rows[0])
    fmt = lambda v: f"{v:,.3g}" if isinstance(v, float) and v < 10 else (
        f"{v:,.0f}" if isinstance(v, float) else str(v))
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(fmt(r[h]) for h in head) + " |" for r in rows]
    return "\n".join(lines)
