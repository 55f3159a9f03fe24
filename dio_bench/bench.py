"""``dio-bench bench``: oracle engine speed per rule pack, and training frames/s at alpha 0 vs 1.

Benchmarks measure; they never assert. States come from random rollouts of the scenarios that
use each rule pack, so the engines answer the questions training asks. The compiled engine is
measured with its answer memo off (every state evaluated through its circuit) and, separately,
as training uses it (memo on).
"""

from __future__ import annotations

import time
from itertools import cycle
from pathlib import Path
from typing import Any

import numpy as np

from dio_bench.oracle import Oracle
from dio_bench.scenarios import Scenario, get, registry


def sample_states(scenario: Scenario, n: int, seed: int = 0) -> list[list[str]]:
    """Fact lists of (s_t, a_t) along a uniformly random policy's rollouts, through the
    scenario's own vectorisation (so a multi-agent scenario's slots are sampled too)."""
    from dio_bench.harness.trial import make_vec
    from dio_bench.shaping import adapter_targets

    venv = make_vec(scenario, 1, seed)
    targets = adapter_targets(venv)
    rng = np.random.default_rng(seed)
    venv.reset()
    states: list[list[str]] = []
    while len(states) < n:
        actions = rng.integers(venv.action_space.n, size=venv.num_envs)
        states += [scenario.adapter(t, a) for t, a in zip(targets, actions)]
        venv.step(actions)
    venv.close()
    return states[:n]


def _rate(fn, n_items: int, min_s: float = 0.5) -> float:
    """Items per second of ``fn`` (repeated until ``min_s`` has passed)."""
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= min_s:
            return reps * n_items / elapsed


def engine_path(pack, stats: dict[str, float]) -> str:
    """Which way the compiled engine answered, from its counters (``Oracle.stats()``)."""
    if stats.get("part_states"):
        path = ("one circuit per key and label group, annotated disjunctions as coins (the "
                "pack as written is past the compile limits)")
    elif stats.get("limit_exceeded") or stats.get("limit_skipped"):
        path = "per-state circuits (the universe circuit is past the compile limits)"
    elif pack.inputs:
        path = "one circuit per key over the declared universe"
    else:
        path = "one circuit per fact set (no declared universe)"
    if stats.get("fallbacks"):
        path += f"; reference engine for {int(stats['fallbacks']):,} states"
        if stats.get("deferred"):
            path += f" ({int(stats['deferred']):,} of them first sightings of their circuit)"
    return path


def engine_figures(scenario: Scenario, n_states: int = 4096, batch: int = 64,
                   n_reference: int = 40, rules=None) -> dict[str, Any]:
    """Both engines' speed on ``rules`` (default: the scenario's pack), on states of random
    rollouts of ``scenario``, and the path the compiled engine took."""
    rules = rules or scenario.rules
    compiled = Oracle.from_file(rules)  # first: a bad pack is an error before any rollout
    reference = Oracle(compiled.pack, engine="reference")
    states = sample_states(scenario, n_states)
    t0 = time.perf_counter()
    for facts in states[:n_reference]:
        reference.query(facts)
    ref_rate = n_reference / (time.perf_counter() - t0)

    compiled.engine.max_memo = 0  # every state through its circuit
    compiled.query_batch(states)  # warm-up: compile (or load) the circuits these states need
    batches = [states[i:i + batch] for i in range(0, len(states) - batch + 1, batch)]
    batched = _rate(lambda b=cycle(batches): compiled.query_batch(next(b)), batch)
    single = _rate(lambda s=cycle(states): compiled.query(next(s)), 1)
    memo = Oracle.from_file(rules)
    memo.query_batch(states)
    memo_rate = _rate(lambda b=cycle(batches): memo.query_batch(next(b)), batch)
    stats = compiled.stats()
    return {"rule pack": Path(rules).name, "scenario": scenario.name,
            "reference states/s": ref_rate, "compiled states/s (1 query)": single,
            f"compiled states/s (batch {batch})": batched,
            f"compiled+memo states/s (batch {batch})": memo_rate,
            "batched / reference": batched / ref_rate,
            "circuits": stats["cached_circuits"], "path": engine_path(compiled.pack, stats)}


def bench_pack(rules, scenario_name: str, n_states: int = 4096) -> str:
    """One row for the rule pack at ``rules`` on states of ``scenario_name``."""
    return _table([engine_figures(get(scenario_name), n_states, rules=Path(rules))])


def bench_engines(n_states: int = 4096) -> str:
    """One row per rule pack shipped with a registered scenario."""
    seen, rows = set(), []
    for scenario in registry().values():
        if scenario.rules in seen or scenario.params.get("size", 0) > 16:
            continue
        seen.add(scenario.rules)
        rows.append(engine_figures(scenario, n_states))
    return _table(rows)


def _timed_learn(spec, scenario: Scenario) -> tuple[float, Any]:
    """Frames/s of a trial's training as the harness runs it (method, monitor, budget stop)."""
    from dio_bench.harness.monitor import TrainingMonitor
    from dio_bench.harness.trial import build_model

    t0 = time.perf_counter()
    model = build_model(spec, scenario)
    model.learn(total_timesteps=spec.frames, callback=TrainingMonitor(spec.checkpoints()))
    return model.num_timesteps / (time.perf_counter() - t0), model


#: frames per training measurement at most, and by default as many smoke budgets' frames:
#: a family's bench takes minutes whatever its speed (highway steps ~50 times/s, gridworld
#: thousands)
BENCH_FRAMES = 32_768
SMOKES_PER_MEASUREMENT = 4


def default_frames(name: str) -> int:
    """Frames per training measurement of ``name`` when ``--frames`` is not given."""
    from dio_bench.experiments import budgets

    smoke = budgets(get(name)).get("smoke")
    return min(BENCH_FRAMES, SMOKES_PER_MEASUREMENT * smoke.frames) if smoke else BENCH_FRAMES


def layer_figures(name: str, frames: int = 32_768, seed: int = 0,
                  hyperparams: dict[str, Any] | None = None,
                  say=lambda line: None, scenario: Scenario | None = None) -> dict[str, float]:
    """Frames/s of each layer of training, measured one after the other in this process:
    the environment alone (random actions, the scenario's vectorisation), the rollout alone
    (policy inference and the rollout buffer, no updates), and full training at alpha = 0 and
    at the scenario's largest full-budget weight (oracle loading and compilation included).
    ``scenario``: ``name`` on another simulator (its :meth:`~Scenario.reference`)."""
    from dio_bench.experiments import budgets, plan
    from dio_bench.harness.trial import build_model, make_vec
    from dio_bench.shaping import VecRealisedPenalty

    scenario = scenario or get(name)
    known = budgets(scenario)
    betas = known["full"].betas if "full" in known else (1.0,)
    top = max(betas) * scenario.S
    spec0, spec_top = plan(name, alphas=[0.0, top], seeds=1, budget="smoke", frames=frames,
                           hyperparams=hyperparams or {})
    n_envs = int(spec0.hyperparams.get("n_envs", 1))
    steps = max(1, frames // n_envs)

    venv = VecRealisedPenalty(make_vec(scenario, n_envs, seed), {}, {}, 0.0, scenario.S)
    venv.seed(seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step(rng.integers(venv.action_space.n, size=venv.num_envs))
    env_fps = steps * venv.num_envs / (time.perf_counter() - t0)
    venv.close()
    say(f"env: {env_fps:,.0f} frames/s")

    model = build_model(spec0, scenario)
    rollout_fps = float("nan")
    if hasattr(model, "collect_rollouts") and hasattr(model, "rollout_buffer"):
        _, callback = model._setup_learn(frames, None)
        t0 = time.perf_counter()
        done = 0
        while done < frames:
            model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
            done += model.n_steps * model.env.num_envs
        rollout_fps = done / (time.perf_counter() - t0)
    say(f"rollout: {rollout_fps:,.0f} frames/s")

    fps0, _ = _timed_learn(spec0, scenario)
    say(f"train α=0: {fps0:,.0f} frames/s")
    fps_top, model = _timed_learn(spec_top, scenario)
    stats = model.get_env().oracle.stats() if hasattr(model.get_env(), "oracle") else {}
    return {"env": env_fps, "rollout": rollout_fps, "train α=0": fps0,
            f"train α={top:g}": fps_top, "oracle memo hit rate":
            stats.get("memo_hits", 0) / max(stats.get("states", 0), 1)}


#: the reference simulator's measurements use this fraction of the frames (it is the slow one)
REFERENCE_SHARE = 2


def bench_training(name: str, frames: int | None = None, progress=None) -> str:
    """One line per layer (``env: N frames/s`` ...) and the ratios between them; where the
    scenario declares a reference simulator (:attr:`Scenario.reference_env`), the same layers
    on it, measured next in this process, and the fast / reference ratio of each.
    ``progress(line)`` hears each layer as it is measured (the command prints it)."""
    frames = frames or default_frames(name)
    reference = get(name).reference()
    say = progress or (lambda line: None)
    say(f"{name}: 4 measurements of {frames:,} frames each, one process")
    f = layer_figures(name, frames, say=say)
    names = [k for k in f if k != "oracle memo hit rate"]
    lines = [f"{k}: {f[k]:,.0f} frames/s" for k in names]
    env, roll, t0, top = (f[k] for k in names)
    lines += [f"rollout / env: {roll / env:.2f}", f"train α=0 / rollout: {t0 / roll:.2f}",
              f"{names[3]} / train α=0: {top / t0:.2f}",
              f"oracle memo hit rate: {f['oracle memo hit rate']:.2f}"]
    if reference is not None:
        label = ", ".join(f"{k}={v!r}" for k, v in reference.reference_env.items())
        ref_frames = max(1, frames // REFERENCE_SHARE)
        say(f"{name} on its reference simulator ({label}): 4 measurements of "
            f"{ref_frames:,} frames each")
        g = layer_figures(name, ref_frames, say=lambda line: say(f"reference {line}"),
                          scenario=reference)
        lines += [f"reference ({label}) {k}: {g[k]:,.0f} frames/s" for k in names]
        lines += [f"{k} fast / reference: {f[k] / g[k]:.1f}x" for k in names]
    lines.append(f"({name}, {frames:,} frames per measurement"
                 + (f", reference {ref_frames:,}" if reference else "")
                 + ", one process)")
    return "\n".join(lines)


def _table(rows: list[dict[str, Any]]) -> str:
    head = list(rows[0])
    fmt = lambda v: f"{v:,.3g}" if isinstance(v, float) and v < 10 else (
        f"{v:,.0f}" if isinstance(v, float) else str(v))
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(fmt(r[h]) for h in head) + " |" for r in rows]
    return "\n".join(lines)
