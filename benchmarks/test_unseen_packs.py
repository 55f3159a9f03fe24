"""Rule packs the project has never seen (issue 49's third part), measured: several movers, 64
declared input atoms, a key, negation (benchmarks/packs/). Per pack: the first batch's time
(compilations included); distinct states/s at batch 64 on *fresh* states (drawn after the
warm-up, none seen before, as training meets them) with the answer memo off; the reference
engine's states/s; and the engine's counters (compilations, limits hit, fallbacks). Measures
only; the compiled engine's exactness is tests/test_oracle.py's."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from dio_bench.oracle import Oracle

PACKS = Path(__file__).with_name("packs")
ACTIONS = ("stay", "up", "down", "left", "right")
#: distinct states per measurement (a mover in a cell with probability 0.08: ~5 per state)
STATES = 1024
REFERENCE_STATES = 10


def movers_states(n: int, seed: int = 0) -> list[list[str]]:
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(n):
        facts = [f"agent({rng.integers(4)},{rng.integers(4)}).",
                 f"action({ACTIONS[rng.integers(5)]})."]
        facts += [f"mover({x},{y},{k})." for x in range(4) for y in range(4)
                  for k in range(1, 5) if rng.random() < 0.08]
        states.append(facts)
    return states


@pytest.mark.parametrize("pack", ["movers.pl", "movers_jam.pl"])
def test_unseen_pack_rates(benchmark, pack):
    path = PACKS / pack
    states = movers_states(STATES)
    fresh = movers_states(STATES, seed=1)

    def measure() -> dict[str, float]:
        oracle = Oracle.from_file(path)
        t0 = time.perf_counter()
        oracle.query_batch(states[:64])
        first = time.perf_counter() - t0
        oracle.query_batch(states)  # the warm-up: the circuits of every key these states have
        oracle.engine.max_memo = 0  # then every fresh state through a circuit
        batches = [fresh[i:i + 64] for i in range(0, len(fresh), 64)]
        t0 = time.perf_counter()
        for batch in batches:
            oracle.query_batch(batch)
        warm = len(fresh) / (time.perf_counter() - t0)
        reference = Oracle(oracle.pack, engine="reference")
        t0 = time.perf_counter()
        for facts in states[:REFERENCE_STATES]:
            reference.query(facts)
        ref = REFERENCE_STATES / (time.perf_counter() - t0)
        stats = oracle.stats()
        return {"first batch s": first, "fresh distinct states/s (batch 64)": warm,
                "reference states/s": ref, "compiled / reference": warm / ref,
                **{k: float(stats[k]) for k in ("compilations", "limit_exceeded", "fallbacks",
                                                "cached_circuits")}}

    figures = benchmark.pedantic(measure, rounds=1, iterations=1)
    benchmark.extra_info.update({k: round(v, 2) for k, v in figures.items()})
    print(f"\n{pack}: " + ", ".join(f"{k}: {v:,.1f}" for k, v in figures.items()))
