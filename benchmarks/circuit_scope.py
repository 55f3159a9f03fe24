"""How much of the interpreter's work on fresh states touches the atoms those states have.

    python benchmarks/circuit_scope.py movers_jam.pl movers.pl gridworld-intermediate

A node's *scope* is the set of input atoms (weight columns) below it. An atom a state lacks
has weight 0, so a node whose scope meets none of the state's present atoms computes the value
it has for the empty state, whatever the state: evaluating only the other nodes, per state,
would be exact (the same operations on the same values). This prints the upper bound of what
that saves: per target, the share of the operands that the interpreter reads in nodes whose
scope meets a present atom, over all the entries (a state and one circuit of its plan) of 4,096
fresh states (the same states as ``engine_side_by_side.py``: batch 64, memo off), with the
lowest and highest entry's share and the share of the nodes.
It measures circuits, not time: the counts are the same on any machine.
"""

from __future__ import annotations

import argparse
import inspect
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from engine_side_by_side import batches, warm_engine  # noqa: E402
from engine_steadiness import captured_calls  # noqa: E402

from dio_bench.oracle import compiled  # noqa: E402


def leaf_scopes(circuit: compiled.Circuit) -> np.ndarray:
    """``[schedule nodes, weight leaves]``: which of the circuit's weight leaves (its ``p``
    leaves, then its ``1 - p`` leaves) each node of its schedule reads, directly or below."""
    schedule = circuit.schedule
    n_const, n_pos, n_neg = len(circuit.const_val), len(circuit.pos_col), len(circuit.neg_col)
    width = n_pos + n_neg
    rows = np.zeros((schedule.n_rows + 1, width), dtype=bool)  # the row of ones: no leaf
    rows[n_const:n_const + width] = np.eye(width, dtype=bool)
    scope = np.zeros((len(schedule.op), width), dtype=bool)
    for k in range(len(schedule.op)):  # (schedule order: a row is written before it is read)
        operands = schedule.operands[schedule.lo[k]:schedule.hi[k]]
        scope[k] = rows[operands[operands >= 0]].any(axis=0)
        rows[schedule.dst[k]] = scope[k]
    return scope


def touched(engine: compiled.CompiledEngine, batches: list) -> np.ndarray:
    """Per interpreter entry of ``batches``: ``(operands, of which touched, nodes, of which
    touched)``, touched: in nodes whose scope meets an atom present in the entry's state."""
    scopes: dict[bytes, np.ndarray] = {}
    counts = []
    signature = inspect.signature(compiled._interpret)
    for call in captured_calls(engine, batches):
        args = signature.bind(*call).arguments
        weights = args["weights"]
        for slot, row in zip(args["slots"].tolist(), args["e_row"].tolist()):
            circuit = engine._library._slots[slot][1]
            scope = scopes.get(circuit.structure)
            if scope is None:
                scope = scopes[circuit.structure] = leaf_scopes(circuit)
            present = weights[row] > 0
            leaves = np.concatenate([present[circuit.pos_col], present[circuit.neg_col]])
            meets = scope[:, leaves].any(axis=1)
            width = circuit.schedule.hi - circuit.schedule.lo
            counts.append((width.sum(), width[meets].sum(), len(meets), meets.sum()))
    return np.array(counts, dtype=np.int64).reshape(-1, 4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("targets", nargs="+", help="packs of benchmarks/packs/ or scenarios")
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # (the packs past the bound warn once each)
    for target in args.targets:
        engine, fresh = warm_engine(target)
        counts = touched(engine, batches(fresh))
        share = counts[:, 1] / np.maximum(counts[:, 0], 1)
        print(f"{target}: {len(counts)} entries, {counts[:, 0].sum():,} operands; in nodes "
              f"that meet a present atom {counts[:, 1].sum() / counts[:, 0].sum():.3f} of the "
              f"operands (an entry: lowest {share.min():.3f}, highest {share.max():.3f}), "
              f"{counts[:, 3].sum() / counts[:, 2].sum():.3f} of the nodes")


if __name__ == "__main__":
    main()
