"""Per-query latency and batched throughput of both oracle engines, per shipped rule pack, and
a soak of 1,000,000 queries that records resident memory after warm-up."""

from __future__ import annotations

import resource
from itertools import cycle

import numpy as np
import pytest

from dio_bench import Oracle
from dio_bench.bench import sample_states
from dio_bench.scenarios import registry


def _packs():
    seen = {}
    for s in registry().values():
        if s.rules not in seen and s.params.get("size", 0) <= 16:
            seen[s.rules] = s
    return list(seen.values())


SCENARIOS = _packs()
IDS = [s.rules.name for s in SCENARIOS]


@pytest.fixture(scope="module", params=SCENARIOS, ids=IDS)
def states(request):
    return request.param, sample_states(request.param, 2048)


def test_reference_query(benchmark, states):
    scenario, facts = states
    oracle = Oracle.from_file(scenario.rules, engine="reference")
    it = cycle(facts)
    benchmark.pedantic(lambda: oracle.query(next(it)), rounds=30, iterations=1)


def test_compiled_query(benchmark, states):
    scenario, facts = states
    oracle = Oracle.from_file(scenario.rules)
    oracle.engine.max_memo = 0
    oracle.query_batch(facts)
    it = cycle(facts)
    benchmark(lambda: oracle.query(next(it)))


@pytest.mark.parametrize("memo", [False, True], ids=["circuits", "memo"])
def test_compiled_batch64(benchmark, states, memo):
    scenario, facts = states
    oracle = Oracle.from_file(scenario.rules)
    if not memo:
        oracle.engine.max_memo = 0
    oracle.query_batch(facts)
    batches = cycle([facts[i:i + 64] for i in range(0, len(facts) - 63, 64)])
    benchmark(lambda: oracle.query_batch(next(batches)))
    benchmark.extra_info["states_per_round"] = 64


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def test_soak_one_million_queries(benchmark):
    """Distinct states far beyond the memo's bound: memory must stay flat after warm-up."""
    scenario = registry()["gridworld-dense"]
    oracle = Oracle.from_file(scenario.rules)
    base = sample_states(scenario, 4096, seed=1)
    rng = np.random.default_rng(0)
    universe = [a for a in oracle.pack.inputs]
    rss = []

    def soak():
        served = 0
        while served < 1_000_000:
            batch = []
            for facts in (base[i] for i in rng.integers(0, len(base), 64)):
                extra = universe[int(rng.integers(len(universe)))]
                batch.append(facts + [f"{rng.choice([0.3, 0.6, 0.9])}::{extra}."])
            oracle.query_batch(batch)
            served += 64
            if served % 64_000 == 0:
                rss.append(_rss_mb())

    benchmark.pedantic(soak, rounds=1, iterations=1)
    benchmark.extra_info["rss_mb_every_64k"] = [round(r, 1) for r in rss]
    benchmark.extra_info["rss_growth_after_warmup_mb"] = round(max(rss[3:]) - rss[3], 1)
    benchmark.extra_info["oracle_stats"] = {k: v for k, v in oracle.stats().items()
                                            if k != "engine"}
