"""Rule packs the project has never seen (issue 49's third part), measured: several movers, 64
declared input atoms, a key, negation (benchmarks/packs/). Per pack: the first batch's time
(compilations included); distinct states/s at batch 64 on *fresh* states (drawn after the
warm-up, none seen before, as training meets them) with the answer memo off, the median of
the passes over at least ``WINDOW_S`` seconds, wall-clock and in this process's CPU time
(which a busy machine inflates less), with the slowest and fastest pass; the reference
engine's states/s; and the engine's counters (compilations, limits hit, fallbacks). Measures
only; the compiled engine's exactness is tests/test_oracle.py's."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

import numpy as np
import pytest

from dio_bench.oracle import Oracle

PACKS = Path(__file__).with_name("packs")
ACTIONS = ("stay", "up", "down", "left", "right")
#: distinct states of the warm-up, and fresh ones measured (about 5 movers each)
STATES = 1024
FRESH = 4096
#: of issue 49's kind (several movers, tens of declared input atoms, a key, negation), and two
#: with a label over pairs of movers (past the compile bound as written; per label group, with
#: coins and the vtree ordered by input atom, they compile: docs/performance.md)
PACK_FILES = ["movers.pl", "movers_heading.pl", "movers_pairs.pl", "movers_jam.pl"]
REFERENCE_STATES = 10
#: passes over the fresh states: at least ``PASSES``, for at least ``WINDOW_S`` seconds (the
#: rate is their median). A pass of 4,096 states takes 10-40 ms, and this VM has slow moments
#: of about a second at 0.6x (benchmarks/engine_steadiness.py): three passes in a row fell
#: inside one whole, so a run measured the moment, not the engine
PASSES = 3
WINDOW_S = 5.0


def movers_states(n: int, seed: int = 0, inputs: Sequence[str] | None = None,
                  present: float = 5.0) -> list[list[str]]:
    """``n`` states: the agent's cell and action, and each atom of ``inputs`` (default:
    movers.pl's ``mover(X,Y,K)``) present with probability ``present / len(inputs)``."""
    inputs = inputs or [f"mover({x},{y},{k})" for x in range(4) for y in range(4)
                        for k in range(1, 5)]
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(n):
        facts = [f"agent({rng.integers(4)},{rng.integers(4)}).",
                 f"action({ACTIONS[rng.integers(5)]})."]
        facts += [f"{atom}." for atom in inputs if rng.random() < present / len(inputs)]
        states.append(facts)
    return states


@pytest.mark.parametrize("pack", PACK_FILES)
def test_unseen_pack_rates(benchmark, pack):
    path = PACKS / pack
    inputs = Oracle.from_file(path).pack.inputs
    states = movers_states(STATES, inputs=inputs)
    fresh = movers_states(FRESH, seed=1, inputs=inputs)

    def measure() -> dict[str, float]:
        oracle = Oracle.from_file(path)
        t0 = time.perf_counter()
        oracle.query_batch(states[:64])
        first = time.perf_counter() - t0
        # a pack whose states the reference engine answers (past every compile bound: a few
        # states/s) is measured on 64 fresh states
        n = 64 if oracle.stats()["fallbacks"] else FRESH
        oracle.query_batch(states[:n])  # the warm-up: the circuits of every key these states have
        oracle.engine.max_memo = 0  # then every fresh state through a circuit
        batches = [fresh[i:i + 64] for i in range(0, n, 64)]
        rates, cpu_rates = [], []
        start = time.perf_counter()
        # (with the memo off, every pass is the same work)
        while len(rates) < PASSES or time.perf_counter() - start < WINDOW_S:
            t0, c0 = time.perf_counter(), time.process_time()
            for batch in batches:
                oracle.query_batch(batch)
            rates.append(n / (time.perf_counter() - t0))
            cpu_rates.append(n / max(time.process_time() - c0, 1e-9))
        warm = float(np.median(rates))
        # the reference engine on fresh states too (on all of them where the compiled engine
        # answered them from the reference: the same states, side by side)
        reference = Oracle(oracle.pack, engine="reference")
        ref_states = fresh[:n] if n == 64 else fresh[:REFERENCE_STATES]
        t0 = time.perf_counter()
        for facts in ref_states:
            reference.query(facts)
        ref = len(ref_states) / (time.perf_counter() - t0)
        stats = oracle.stats()
        return {"first batch s": first, "fresh distinct states/s (batch 64)": warm,
                "the same, CPU time": float(np.median(cpu_rates)),
                "slowest pass": float(np.min(rates)), "fastest pass": float(np.max(rates)),
                "passes": float(len(rates)),
                "reference states/s": ref, "compiled / reference": warm / ref,
                **{k: float(stats[k]) for k in ("compilations", "limit_exceeded", "fallbacks",
                                                "part_states", "cached_circuits")}}

    figures = benchmark.pedantic(measure, rounds=1, iterations=1)
    benchmark.extra_info.update({k: round(v, 2) for k, v in figures.items()})
    print(f"\n{pack}: " + ", ".join(f"{k}: {v:,.1f}" for k, v in figures.items()))
