"""The compiled engine's cost over time, split: whole batches, and the interpreter alone
replaying the very calls those batches made, in alternating rounds.

    python benchmarks/engine_steadiness.py movers_jam.pl --seconds 60

What one round of each costs is the same work every time (the same fresh states, batch 64,
answer memo off; the same arrays for the interpreter), so a change in its time is the
machine's, not the engine's: a slow moment of a shared host slows both sides of a round
alike, and their difference (the Python side: reading facts, plans, entries) stays a steady
share. This is how docs/performance.md tells this VM's slow moments from the engine's cost.
Per second of the run it prints each side's mean microseconds per state over that second's
rounds (a round is 4,096 states: tens of milliseconds); then the best, median and worst
round of each, the worst/best ratio, and the interpreter's share of a batch.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from engine_side_by_side import FRESH, batches, warm_engine  # noqa: E402

from dio_bench.oracle import compiled  # noqa: E402


def captured_calls(engine, batches: list) -> list[tuple]:
    """The interpreter's arguments for each of ``batches`` (``out``, the last, copied, so that
    a replay writes into an array of its own)."""
    calls: list[tuple] = []
    interpret = compiled._interpret

    def capture(*args):
        calls.append(args[:-1] + (args[-1].copy(),))
        interpret(*args)

    compiled._interpret = capture
    try:
        for batch in batches:
            engine.query_batch(batch)
    finally:
        compiled._interpret = interpret
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("target", help="a pack of benchmarks/packs/ or a scenario")
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # (the packs past the bound warn once each)
    engine, fresh = warm_engine(args.target)
    fresh_batches = batches(fresh)  # (sliced once, untimed)
    calls = captured_calls(engine, fresh_batches)
    rounds: list[tuple[float, float, float]] = []
    start = time.perf_counter()
    while time.perf_counter() - start < args.seconds:
        t0 = time.perf_counter()
        for batch in fresh_batches:
            engine.query_batch(batch)
        t1 = time.perf_counter()
        for call in calls:
            compiled._interpret(*call)
        t2 = time.perf_counter()
        rounds.append((t0 - start, (t1 - t0) / FRESH * 1e6, (t2 - t1) / FRESH * 1e6))
    table = np.array(rounds)
    print("second  rounds  batch us/state  interpreter us/state")
    for second in range(int(table[-1, 0]) + 1):
        part = table[table[:, 0].astype(int) == second]
        if len(part):
            print(f"{second:6d}  {len(part):6d}  {part[:, 1].mean():14.2f}  "
                  f"{part[:, 2].mean():20.2f}")
    for col, name in ((1, "batch"), (2, "interpreter")):
        best, median, worst = np.min(table[:, col]), np.median(table[:, col]), np.max(table[:, col])
        print(f"{args.target}: {name} us/state best {best:.2f}, median {median:.2f}, "
              f"worst {worst:.2f} (worst/best {worst / best:.2f}) over {len(table)} rounds")
    share = table[:, 2] / table[:, 1]
    print(f"{args.target}: the interpreter's share of a batch {np.min(share):.2f}-"
          f"{np.max(share):.2f} (median {np.median(share):.2f})")


if __name__ == "__main__":
    main()
