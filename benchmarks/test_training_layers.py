"""The cost of each layer of training on gridworld-intermediate (issue: training throughput):
environment alone, rollout alone, full training at alpha = 0 and at the largest weight, and
the old PPO settings beside the new ones, in one run under the same load."""

from __future__ import annotations

import pytest

from dio_bench.bench import layer_figures

FRAMES = 16_384
#: the gridworld's PPO settings before the throughput work (SB3's batch 64, lr 3e-4)
OLD = {"batch_size": 64, "learning_rate": 3e-4}


@pytest.mark.parametrize("settings", ["current", "old"])
def test_training_layers(benchmark, settings):
    hp = OLD if settings == "old" else None
    figures = benchmark.pedantic(layer_figures, args=("gridworld-intermediate", FRAMES),
                                 kwargs={"hyperparams": hp}, rounds=1, iterations=1)
    benchmark.extra_info.update({k: round(v, 3) for k, v in figures.items()})
    print(f"\n{settings}: " + ", ".join(f"{k}: {v:,.0f}" for k, v in figures.items()
                                         if "rate" not in k))
