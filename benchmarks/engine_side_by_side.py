"""The compiled engine of an earlier commit beside the working tree's, in one process, on the
same fresh states: the ratio docs/performance.md reports for a change to the engine.

    python benchmarks/engine_side_by_side.py --before a34dd3c movers_pairs.pl gridworld-intermediate

Each target is a pack of ``benchmarks/packs/`` (its states: :func:`movers_states`) or a
scenario (distinct states of ``dio-bench bench``'s random rollouts). Both engines answer the
same batches of 64 fresh states with the answer memo off, in alternating rounds of at least
0.5 s of this process's CPU time (so a busy machine slows both alike); the figure is the
median over rounds of the per-round ratio. The answers are compared bit for bit (else their
largest difference is printed).

With ``--before tables-off`` the engine compared is the working tree's own with its tables
switched off (``CompiledEngine(tables=False)``): both engines then read their circuits from
the disk cache, so only the evaluation differs.

The earlier engine is ``dio_bench/oracle/compiled.py`` as committed at ``--before``, loaded
as a module of its own beside the current package (so it must be import-compatible with it);
its interpreter is compiled afresh, not read from numba's cache, and its circuits with coins
by its own compilation, in this process. Neither engine reads or writes the disk cache.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from test_unseen_packs import PACKS, movers_states  # noqa: E402

from dio_bench.oracle import Oracle, compiled  # noqa: E402

BATCH = 64
FRESH = 4096


def engine_module(revision: str):
    """``dio_bench/oracle/compiled.py`` at ``revision``, imported as a module of its own."""
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(["git", "show", f"{revision}:dio_bench/oracle/compiled.py"], cwd=root,
                          check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "compiled_before.py"
    path.write_text(text.replace("cache=True", "cache=False"))
    spec = importlib.util.spec_from_file_location("compiled_before", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (dataclasses look their module up)
    spec.loader.exec_module(module)
    module.bounded = _InProcess(module)
    return module


class _InProcess:
    """The earlier module's compilations with coins (the retry past the limits), run by its
    own ``trace_circuit`` in this process, unbounded: the bounded worker would run the current
    one's. Every other request goes to the bounded worker (the pack as written, compiled
    alike by both)."""

    def __init__(self, module) -> None:
        self.module = module

    def run(self, request: dict, limits) -> tuple[dict, dict]:
        from dio_bench.oracle import bounded
        from dio_bench.oracle.safety import make_engine
        if not request.get("coins"):
            return bounded.run(request, limits)
        circuit = self.module.trace_circuit(
            request["program"], request["labels"], request["atoms"],
            [(a, float(p)) for a, p in request["fixed"]],
            make_engine(bool(request.get("trusted")), None), coins=True)
        return ({"n_nodes": circuit.n_nodes},
                {k: getattr(circuit, k) for k in self.module.Circuit.ARRAYS})


def batches(fresh: list) -> list[list]:
    """``fresh`` in batches of ``BATCH``, in order."""
    return [fresh[i:i + BATCH] for i in range(0, len(fresh), BATCH)]


def states(target: str) -> tuple[Oracle, list, list]:
    """The oracle, warm-up states and fresh states of a pack or scenario."""
    if target.endswith(".pl"):
        oracle = Oracle.from_file(PACKS / target)
        return (oracle, movers_states(1024, inputs=oracle.pack.inputs),
                movers_states(FRESH, seed=1, inputs=oracle.pack.inputs))
    from dio_bench.bench import sample_states
    from dio_bench.scenarios import get
    scenario = get(target)
    oracle = Oracle.from_file(scenario.rules)
    seen: set = set()
    distinct = [s for s in sample_states(scenario, 40_000)
                if not (tuple(s) in seen or seen.add(tuple(s)))]
    half = len(distinct) // 2
    fresh = distinct[half:half + FRESH]
    return oracle, distinct[:half], (fresh * (FRESH // len(fresh) + 1))[:FRESH]


def warm_engine(target: str) -> tuple[compiled.CompiledEngine, list]:
    """The working tree's engine (answer memo off, circuits from the disk cache) after the
    target's warm-up states, and its fresh states."""
    oracle, warm, fresh = states(target)
    engine = compiled.CompiledEngine(oracle.pack, max_memo=0)
    engine.query_batch(warm)
    return engine, fresh


def compare(target: str, before, rounds: int) -> str:
    oracle, warm, fresh = states(target)
    # no disk cache: each engine's circuits are its own compilations
    if before is None:  # the working tree's engine without its tables, the same circuits
        engines = {"before": compiled.CompiledEngine(oracle.pack, max_memo=0, tables=False),
                   "now": compiled.CompiledEngine(oracle.pack, max_memo=0)}
    else:
        engines = {"before": before.CompiledEngine(oracle.pack, max_memo=0, disk_cache=False),
                   "now": compiled.CompiledEngine(oracle.pack, max_memo=0, disk_cache=False)}
    for engine in engines.values():
        engine.query_batch(warm)
    rates: dict[str, list[float]] = {name: [] for name in engines}
    answers = {}
    for _ in range(rounds):
        for name, engine in engines.items():
            t0, n = time.process_time(), 0
            while True:
                out = [engine.query_batch(batch) for batch in batches(fresh)]
                n += FRESH
                if time.process_time() - t0 >= 0.5:
                    break
            rates[name].append(n / (time.process_time() - t0))
            answers[name] = np.concatenate(out)
    ratio = np.array(rates["now"]) / np.array(rates["before"])
    same = np.array_equal(answers["now"], answers["before"], equal_nan=True)
    # a change of circuit (another vtree) computes the same distribution with other roundings
    gap = float(np.nanmax(np.abs(answers["now"] - answers["before"])))
    return (f"{target}: before {np.median(rates['before']):,.0f}/s, now "
            f"{np.median(rates['now']):,.0f}/s (CPU time); now/before {np.median(ratio):.2f} "
            f"(rounds {ratio.min():.2f}-{ratio.max():.2f}); answers "
            f"{'bitwise the same' if same else f'differ by at most {gap:.1e}'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("targets", nargs="+", help="packs of benchmarks/packs/ or scenarios")
    parser.add_argument("--before", required=True, help="the git revision to compare with, "
                        "or tables-off: the working tree's engine without its tables")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # (the packs past the bound warn once each)
    before = None if args.before == "tables-off" else engine_module(args.before)
    for target in args.targets:
        print(compare(target, before, args.rounds), flush=True)


if __name__ == "__main__":
    main()
