"""Wall time of a 4-trial sweep on 1 and on 2 local workers (issue target: 2 workers ≤ 0.6×)."""

from __future__ import annotations

import time

from dio_bench.harness.executors import Sweep
from dio_bench.experiments import plan
from dio_bench.store import Store

WALL: dict[int, float] = {}


def _sweep(tmp_path, workers: int) -> float:
    specs = plan("gridworld-intermediate", alphas=[0, 1], seeds=2, frames=16_384,
                 deploy_episodes=10)
    store = Store(tmp_path / f"w{workers}.sqlite")
    t0 = time.perf_counter()
    Sweep(store, specs).run("local", workers)
    return time.perf_counter() - t0


def test_sweep_one_worker(benchmark, tmp_path):
    WALL[1] = benchmark.pedantic(_sweep, args=(tmp_path, 1), rounds=1, iterations=1)


def test_sweep_two_workers(benchmark, tmp_path):
    WALL[2] = benchmark.pedantic(_sweep, args=(tmp_path, 2), rounds=1, iterations=1)
    if 1 in WALL:
        benchmark.extra_info["wall_ratio_2_over_1"] = WALL[2] / WALL[1]
        print(f"\n4-trial sweep: 1 worker {WALL[1]:.1f} s, 2 workers {WALL[2]:.1f} s, "
              f"ratio {WALL[2] / WALL[1]:.2f}")
