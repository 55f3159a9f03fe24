"""Compiled engine: ground and compile once, then answer whole batches with numpy.

How it stays exact: the input facts are compiled as probabilistic facts whose probabilities are
placeholders, and ProbLog's own SDD evaluation is run once with a *tracing* semiring, which
records every sum, product, complement and normalisation ProbLog performs (smoothing and
annotated-disjunction constraints included) as a flat arithmetic circuit. Evaluating that
circuit with the real weights of a batch is then a handful of vectorised numpy operations per
circuit level. A fact that is absent gets weight 0, one asserted plainly weight 1.

Which circuit answers a query: the facts are split into atoms of the rule pack's declared
universe (``dio_input/1``: re-weightable, absent ones weigh 0) and the rest, the *key* (atoms
with their probabilities). One circuit is compiled per key, with the universe atoms as weights
and the key facts baked in, and kept in a bounded LRU cache (and on disk). Without a declared
universe the key is the whole fact set. Facts whose
predicate the pack never mentions are dropped (they cannot change any label); facts that are
not plain ground facts (rules, disjunctions) go to the reference engine.

Every compilation runs in a bounded worker process (:mod:`dio_bench.oracle.bounded`: a time
and a memory limit, in any thread). Past a limit the engine falls back, exactly, to circuits
over only the atoms each state has, then to the reference engine.

``stats()`` counts memo hits, circuit hits, compilations, limits hit and fallbacks: nothing is
silently approximated.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import problog.version
from problog import get_evaluatable
from problog.evaluator import Semiring
from problog.logic import Term
from problog.program import PrologString

from dio_bench.errors import RulePackError
from dio_bench.oracle import bounded
from dio_bench.oracle.bounded import LimitExceeded, Limits, WorkerError
from dio_bench.oracle.reference import ReferenceEngine
from dio_bench.oracle.rulepack import RulePack

_ADD, _MUL, _DIV, _COMP = 0, 1, 2, 3  # circuit operations; _COMP is 1 - a
_NARY = {_ADD: (np.add, np.sum), _MUL: (np.multiply, np.prod)}
_NOT_PLAIN = ("", 0.0, -3)  # memoised "not a plain ground fact"
_NON_GROUND = re.compile(r"(?:^|[(,\[\s])[A-Z_]")


@dataclass
class Circuit:
    """A flat arithmetic circuit over ``len(params)`` input weights, ``len(outputs)`` labels.

    Nodes are numbered so that every group of nodes computed together is a contiguous range:
    constants, then parameter weights p, then complements 1 - p, then the levels. Inner nodes
    are n-ary sums and products (chains of ProbLog's binary operations merged, so the circuit
    is shallow), quotients and complements. Level ``k`` computes nodes
    ``bounds[k]:bounds[k+1]`` with operation ``level_op[k]`` from the operand nodes
    ``idx[ib[k]:ib[k+1]]``, its ``j``-th node taking operands from ``starts[bounds[k] + j]`` on.
    """

    params: dict[str, int]          # canonical atom text -> weight column
    n_nodes: int
    const_val: np.ndarray           # nodes 0 .. len(const_val)
    pos_col: np.ndarray             # then one node per weight p, read from these columns
    neg_col: np.ndarray             # then one node per complement 1 - p
    level_op: np.ndarray
    bounds: np.ndarray              # node range of each level
    idx: np.ndarray
    ib: np.ndarray
    starts: np.ndarray              # per inner node, relative to its level's operands
    outputs: np.ndarray             # node per label (constants are nodes too)

    ARRAYS = ("const_val", "pos_col", "neg_col", "level_op", "bounds", "idx", "ib", "starts",
              "outputs")

    def __post_init__(self) -> None:
        c, p = len(self.const_val), len(self.pos_col)
        self._leaf_ranges = (c, c + p, c + p + len(self.neg_col))
        first = self._leaf_ranges[2]
        self._levels = []
        for k, op in enumerate(self.level_op):
            lo, hi = int(self.bounds[k]), int(self.bounds[k + 1])
            idx = self.idx[self.ib[k]:self.ib[k + 1]]
            starts = self.starts[lo - first:hi - first]
            # uniform arity (the common case) avoids reduceat: a reshape and one reduction
            arity = len(idx) // (hi - lo) if len(idx) == (hi - lo) * (len(idx) // (hi - lo)) \
                and np.all(np.diff(starts) == len(idx) // (hi - lo)) else 0
            self._levels.append((int(op), lo, hi, idx, starts, arity))
        self.structure = hashlib.sha1(b"".join(
            np.ascontiguousarray(a, dtype=np.int64).tobytes() for a in (
                [self.n_nodes, len(self.const_val), len(self.pos_col), len(self.neg_col)],
                self.level_op, self.bounds, self.idx, self.ib, self.starts, self.outputs))).digest()

    def _run_levels(self, v: np.ndarray) -> None:
        """Compute every inner node of ``v[nodes, batch]`` from its leaves, level by level."""
        for op, lo, hi, idx, starts, arity in self._levels:
            g, dest = v[idx], v[lo:hi]
            if op in _NARY:
                ufunc, reduce = _NARY[op]
                if arity == 2:
                    ufunc(g[0::2], g[1::2], out=dest)
                elif arity:
                    reduce(g.reshape(hi - lo, arity, -1), axis=1, out=dest)
                else:
                    ufunc.reduceat(g, starts, axis=0, out=dest)
            elif op == _DIV:
                np.divide(g[0::2], g[1::2], out=dest)
            else:
                np.subtract(1.0, g, out=dest)

    def evaluate(self, weights: np.ndarray) -> np.ndarray:
        """``weights[batch, params]`` (probabilities) -> ``[batch, labels]``."""
        return evaluate_many([(self, weights)])[0]

    def leaves(self, weights: np.ndarray) -> np.ndarray:
        """Values of the leaf nodes (constants, p, 1 - p) for a batch: ``[leaves, batch]``."""
        w = weights.T
        c, p, n = self._leaf_ranges
        v = np.empty((n, weights.shape[0]))
        v[:c] = self.const_val[:, None]
        np.take(w, self.pos_col, axis=0, out=v[c:p])
        np.subtract(1.0, w[self.neg_col], out=v[p:n])
        return v


def evaluate_many(jobs: Sequence[tuple[Circuit, np.ndarray]]) -> list[np.ndarray]:
    """Evaluate several (circuit, weights) jobs; circuits of one structure (the same levels,
    only their constants and weight columns differ: e.g. the same rules for each of the
    agent's moves) run their levels once, side by side on the batch axis."""
    results: list[np.ndarray | None] = [None] * len(jobs)
    by_structure: dict[bytes, list[int]] = {}
    for j, (circuit, _) in enumerate(jobs):
        by_structure.setdefault(circuit.structure, []).append(j)
    for members in by_structure.values():
        first = jobs[members[0]][0]
        blocks = [jobs[j][0].leaves(jobs[j][1]) for j in members]
        v = np.empty((first.n_nodes, sum(b.shape[1] for b in blocks)))
        v[:first._leaf_ranges[2]] = blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=1)
        first._run_levels(v)
        col = 0
        for j, block in zip(members, blocks):
            results[j] = v[first.outputs, col:col + block.shape[1]].T
            col += block.shape[1]
    return results  # type: ignore[return-value]


class _Tracer(Semiring):
    """A semiring whose values are circuit nodes (ints) or folded constants (floats)."""

    def __init__(self) -> None:
        self.ops: list[tuple[int, int, int]] = []   # (op, a, b) for inner nodes; leaves below
        self.leaves: dict[int, tuple[str, float | int]] = {}
        self._memo: dict[tuple, int] = {}
        self._complements: dict[int, int] = {}
        self._n = 0

    def _node(self, key: tuple) -> int:
        node = self._memo.get(key)
        if node is None:
            node = self._memo[key] = self._n
            self._n += 1
            if key[0] in ("c", "p", "n"):
                self.leaves[node] = (key[0], key[1])
            else:
                self.ops.append((node,) + key)  # type: ignore[arg-type]
        return node

    def node(self, v: float | int | tuple) -> int:
        return self._node(("c", float(v[1]))) if isinstance(v, tuple) else v

    # values: ("k", float) is a constant, an int a node
    def one(self):
        return ("k", 1.0)

    def zero(self):
        return ("k", 0.0)

    def is_one(self, v):
        return isinstance(v, tuple) and v[1] == 1.0

    def is_zero(self, v):
        return isinstance(v, tuple) and v[1] == 0.0

    def plus(self, a, b):
        if isinstance(a, tuple) and isinstance(b, tuple):
            return ("k", a[1] + b[1])
        if self.is_zero(a):
            return b
        if self.is_zero(b):
            return a
        a, b = sorted((self.node(a), self.node(b)))
        if self._complements.get(a) == b:
            return ("k", 1.0)  # smoothing: w(x) + w(not x) = p + (1 - p)
        return self._node((_ADD, a, b))

    def times(self, a, b):
        if isinstance(a, tuple) and isinstance(b, tuple):
            return ("k", a[1] * b[1])
        if self.is_zero(a) or self.is_zero(b):
            return ("k", 0.0)
        if self.is_one(a):
            return b
        if self.is_one(b):
            return a
        a, b = sorted((self.node(a), self.node(b)))
        return self._node((_MUL, a, b))

    def negate(self, a):
        if isinstance(a, tuple):
            return ("k", 1.0 - a[1])
        return self._node((_COMP, a, a))

    def normalize(self, a, z):
        if self.is_one(z):
            return a
        if isinstance(a, tuple) and isinstance(z, tuple):
            return ("k", a[1] / z[1])
        if self.is_zero(a):
            return a
        return self._node((_DIV, self.node(a), self.node(z)))

    def value(self, a):
        if isinstance(a, Term) and a.functor == "dio_w":
            return self._node(("p", int(a.args[0])))
        return ("k", float(a))

    def pos_value(self, a, key=None):
        return self.value(a)

    def neg_value(self, a, key=None):
        if isinstance(a, Term) and a.functor == "dio_w":
            k = int(a.args[0])
            pos, neg = self._node(("p", k)), self._node(("n", k))
            self._complements[min(pos, neg)] = max(pos, neg)
            return neg
        return ("k", 1.0 - float(a))

    def result(self, a, formula=None):
        return a

    def is_dsp(self):
        return False

    def is_nsp(self):
        return False

    def in_domain(self, a):
        return True


def compile_circuit(pack: RulePack, atoms: Sequence[str],
                    fixed: Sequence[tuple[str, float]] = (),
                    limits: Limits | None = None) -> Circuit:
    """Ground + compile the pack with ``atoms`` as re-weightable input facts and ``fixed``
    (atom, probability) facts baked in (ProbLog then simplifies them away); trace the circuit.

    ProbLog runs in a bounded worker process: past ``limits`` (default :meth:`Limits.resolve`)
    this raises :class:`~dio_bench.oracle.bounded.LimitExceeded`; a ProbLog error is a
    :class:`~dio_bench.errors.RulePackError`.
    """
    request = {"op": "compile", "program": pack.program_text, "labels": list(pack.labels),
               "atoms": list(atoms), "fixed": [[a, float(p)] for a, p in fixed],
               "trusted": pack.trusted}
    try:
        reply, arrays = bounded.run(request, limits or Limits.resolve())
    except WorkerError as err:
        raise RulePackError(f"compilation failed: {err}", *pack.where(err.line)) from None
    return Circuit(params={atom: k for k, atom in enumerate(atoms)},
                   n_nodes=int(reply["n_nodes"]), **{k: arrays[k] for k in Circuit.ARRAYS})


def trace_circuit(program_text: str, labels: Sequence[str], atoms: Sequence[str],
                  fixed: Sequence[tuple[str, float]], engine) -> Circuit:
    """:func:`compile_circuit`'s work, in this process (the worker runs it): unbounded."""
    params = {atom: k for k, atom in enumerate(atoms)}
    text = (program_text + "\n"
            + "".join(f"dio_w({k})::{atom}.\n" for atom, k in params.items())
            + "".join(f"{atom}.\n" if p == 1.0 else f"{p!r}::{atom}.\n" for atom, p in fixed)
            + "".join(f"query({label}).\n" for label in labels))
    tracer = _Tracer()
    sdd = get_evaluatable("sdd").create_from(PrologString(text), engine=engine)
    result = sdd.evaluate(semiring=tracer)
    by_name = {str(term): value for term, value in result.items()}
    outputs = [tracer.node(by_name.get(label, ("k", 0.0))) for label in labels]
    return _flatten(tracer, params, outputs)


def _flatten(tracer: _Tracer, params: dict[str, int], outputs: list[int]) -> Circuit:
    """Merge chains of sums (products) used once into n-ary sums (products), then schedule."""
    uses = np.zeros(tracer._n, dtype=np.int64)
    for _node, op, a, b in tracer.ops:
        uses[a] += 1
        if op != _COMP:
            uses[b] += 1
    uses[outputs] += 1  # an output is never merged away
    op_of = {node: op for node, op, _a, _b in tracer.ops}
    operands: dict[int, list[int]] = {}
    for node, op, a, b in tracer.ops:  # ops are created after their operands: topological
        if op in (_ADD, _MUL):
            ops = []
            for x in (a, b):
                if op_of.get(x) == op and uses[x] == 1:
                    ops.extend(operands.pop(x))  # x lives on only inside this node
                else:
                    ops.append(x)
            operands[node] = ops
        else:
            operands[node] = [a, b] if op == _DIV else [a]
    depth: dict[int, int] = {}
    for node, _op, _a, _b in tracer.ops:
        if node in operands:
            depth[node] = 1 + max(depth.get(x, 0) for x in operands[node])
    groups: dict[tuple[int, int], list[int]] = {}
    for node in operands:
        groups.setdefault((depth[node], op_of[node]), []).append(node)

    # renumber: leaves by kind, then each level's nodes contiguously
    leaves = {kind: [(n, v) for n, (k, v) in tracer.leaves.items() if k == kind]
              for kind in ("c", "p", "n")}
    order = [n for kind in ("c", "p", "n") for n, _ in leaves[kind]]
    level_op, bounds = [], []
    for (_, op), nodes in sorted(groups.items()):
        level_op.append(op)
        bounds.append(len(order))
        order.extend(nodes)
    bounds.append(len(order))
    new = np.full(max(tracer._n, 1), -1, dtype=np.int64)
    new[order] = np.arange(len(order))
    idx, ib, starts = [], [0], []
    for k in range(len(level_op)):
        first = len(idx)
        for node in order[bounds[k]:bounds[k + 1]]:
            starts.append(len(idx) - first)
            idx.extend(int(new[x]) for x in operands[node])
        ib.append(len(idx))
    i64 = lambda x: np.array(x, dtype=np.int64)
    return Circuit(params=params, n_nodes=max(len(order), 1),
                   const_val=np.array([v for _, v in leaves["c"]], dtype=np.float64),
                   pos_col=i64([v for _, v in leaves["p"]]),
                   neg_col=i64([v for _, v in leaves["n"]]), level_op=i64(level_op),
                   bounds=i64(bounds if level_op else [len(order)]), idx=i64(idx), ib=i64(ib),
                   starts=i64(starts), outputs=new[i64(outputs)])


def parse_fact(fact: str) -> tuple[str, float, tuple[str, int]] | None:
    """``"0.7::seen(a)."`` -> ``("seen(a)", 0.7, ("seen", 1))``; None unless a plain ground fact."""
    text = "".join(fact.split())
    if text.endswith("."):
        text = text[:-1]
    if not text or ":-" in text or ";" in text or _NON_GROUND.search(text):
        return None
    prob = 1.0
    if "::" in text:
        p, text = text.split("::", 1)
        try:
            prob = float(p)
        except ValueError:
            return None
        if not 0.0 <= prob <= 1.0:
            return None
    try:
        term = Term.from_string(text)
    except Exception:
        return None
    return str(term), prob, (str(term.functor), term.arity)


class CompileLimitWarning(RuntimeWarning):
    """A circuit exceeded the compile limits; the engine answers from smaller circuits."""


class CompiledEngine:
    """Same answers as :class:`ReferenceEngine`, at microseconds per state.

    Three layers, each exact: an LRU memo of answers per fact list (an RL agent revisits the
    same local situations constantly), circuits per *key* (the facts outside the declared
    universe) in an LRU cache backed by an on-disk cache, and batched numpy evaluation.

    Every compilation is bounded (``limits``: time and memory, see
    :mod:`dio_bench.oracle.bounded`). When the circuit over a key's whole universe exceeds a
    limit, the states of that key are answered, still exactly, from circuits over only the
    universe atoms each state has (few, usually), and when such a circuit exceeds the limit
    too, by the reference engine (bounded as well). Once one universe circuit was past the
    limits, the universe circuits of further keys are not attempted (those states take the
    same exact path), so an engine spends the limit on them once, not once per key. This is
    warned about once, counted in :meth:`stats` (``limit_exceeded``, ``limit_skipped``,
    ``seen_compilations``, ``fallbacks``) and remembered in the disk cache, so the next trial
    does not spend the limit again.
    """

    name = "compiled"

    def __init__(self, pack: RulePack, max_circuits: int = 512, max_memo: int = 65_536,
                 max_parsed: int = 262_144, disk_cache: "DiskCache | None | bool" = True,
                 limits: Limits | None = None):
        self.pack = pack
        self.max_circuits = max_circuits
        self.max_memo = max_memo
        self.max_parsed = max_parsed
        self.limits = limits or Limits.resolve()
        self._universe = tuple(sorted(pack.inputs))
        self._columns = {atom: k for k, atom in enumerate(self._universe)}
        self._reference = ReferenceEngine(pack, self.limits)
        self._circuits: OrderedDict[object, Circuit] = OrderedDict()
        self._over_limit: dict[object, str] = {}  # circuits known to exceed the limits
        self._universe_exceeded = False
        self._warned = False
        self._memo: OrderedDict[tuple[str, ...], np.ndarray] = OrderedDict()
        self._parsed: dict[str, tuple[str, float, bool, bool] | None] = {}
        self._disk = DiskCache.default() if disk_cache is True else (disk_cache or None)
        self._stats = {"states": 0, "batches": 0, "memo_hits": 0, "circuit_hits": 0,
                       "disk_hits": 0, "compilations": 0, "fallbacks": 0, "evictions": 0,
                       "limit_exceeded": 0, "limit_skipped": 0, "seen_compilations": 0,
                       "compile_s": 0.0, "eval_s": 0.0}

    def stats(self) -> dict[str, float]:
        """Counters: states served, memo and circuit hits, compilations, fallbacks, time."""
        return {**self._stats, "cached_circuits": len(self._circuits), "memo_size": len(self._memo)}

    def _parse(self, fact: str) -> tuple[str, float, int] | None:
        """(atom, probability, column): column is the atom's weight column if it is in the
        universe, -1 for a key atom, -2 for an irrelevant one; None: not a plain ground fact."""
        parsed = parse_fact(fact)
        if parsed is not None:
            atom, prob, sig = parsed
            mentioned = self.pack.mentioned
            if mentioned is not None and sig not in mentioned:
                parsed = (atom, prob, -2)
            else:
                parsed = (atom, prob, self._columns.get(atom, -1))
        if len(self._parsed) >= self.max_parsed:
            self._parsed.clear()
        self._parsed[fact] = parsed if parsed is not None else _NOT_PLAIN
        return parsed

    def _circuit(self, key: object, atoms: Sequence[str] | None = None,
                 fixed: Sequence[tuple[str, float]] | None = None) -> Circuit | None:
        """The circuit for ``key`` (from memory, disk, or compiled); None past the limits.
        ``atoms`` are its weights (default: the universe), ``fixed`` the facts baked in
        (default: the key's)."""
        circuit = self._circuits.get(key)
        if circuit is not None:
            self._circuits.move_to_end(key)
            self._stats["circuit_hits"] += 1
            return circuit
        if key in self._over_limit:
            return None
        if atoms is None:
            atoms, fixed = self._universe, sorted(key)
        circuit = self._disk.load(self.pack, atoms, fixed) if self._disk else None
        if (circuit is None and self._universe_exceeded and self._universe
                and atoms is self._universe):
            # one circuit over the whole universe was past the limits: the others (other keys)
            # most likely are too; not spending the limit again for each is what bounds the
            # engine's total compile time
            self._stats["limit_skipped"] += 1
            self._over_limit[key] = "another universe circuit exceeded the limits"
            return None
        if circuit is not None:
            self._stats["disk_hits"] += 1
        else:
            cause = self._disk.limit_hit(self.pack, atoms, fixed, self.limits) if self._disk else None
            if cause is not None:
                return self._exceeded(key, atoms, f"{cause} (in an earlier run)")
            t0 = time.perf_counter()
            try:
                circuit = compile_circuit(self.pack, atoms, fixed, self.limits)
            except LimitExceeded as err:
                self._stats["compile_s"] += time.perf_counter() - t0
                if self._disk:
                    self._disk.mark_limit(self.pack, atoms, fixed, err.cause, self.limits)
                return self._exceeded(key, atoms, str(err))
            self._stats["compile_s"] += time.perf_counter() - t0
            self._stats["compilations"] += 1
            if self._disk:
                self._disk.save(self.pack, atoms, fixed, circuit)
        self._circuits[key] = circuit
        if len(self._circuits) > self.max_circuits:
            self._circuits.popitem(last=False)
            self._stats["evictions"] += 1
        return circuit

    def _exceeded(self, key: object, atoms: Sequence[str], cause: str) -> None:
        if len(self._over_limit) >= 65_536:
            self._over_limit.clear()
        self._over_limit[key] = cause
        if atoms is self._universe:
            self._universe_exceeded = True
        self._stats["limit_exceeded"] += 1
        if not self._warned and self._universe:  # (without a universe: an error follows)
            self._warned = True
            warnings.warn(f"{self.pack.source}: the circuit over {len(atoms)} input atoms exceeded "
                          f"the compile limits: {cause}; its states are answered exactly from "
                          f"circuits over the atoms each state has (slower; see oracle.stats())",
                          CompileLimitWarning, stacklevel=2)
        return None

    def query_batch(self, batch: Sequence[Sequence[str]]) -> np.ndarray:
        """``[batch, labels]`` probabilities, columns in label declaration order."""
        out = np.empty((len(batch), len(self.pack.labels)))
        groups: dict[frozenset, list[tuple[int, tuple[str, ...], dict[int, float]]]] = {}
        memo, parsed_get, stats = self._memo, self._parsed.get, self._stats
        for i, facts in enumerate(batch):
            memo_key = tuple(facts)
            hit = memo.get(memo_key)
            if hit is not None:
                memo.move_to_end(memo_key)
                out[i] = hit
                stats["memo_hits"] += 1
                continue
            weights: dict[int, float] | None = {}  # universe column -> weight
            key: dict[str, float] = {}  # other atoms -> probability, baked into the circuit
            for fact in facts:
                parsed = parsed_get(fact)
                if parsed is None:
                    parsed = self._parse(fact)
                if parsed is None or parsed is _NOT_PLAIN:
                    weights = None
                    break
                atom, p, col = parsed
                if col >= 0:
                    # the same atom asserted twice: independent facts, P = 1 - prod(1 - p)
                    weights[col] = 1.0 - (1.0 - weights[col]) * (1.0 - p) if col in weights else p
                elif col == -1:
                    key[atom] = 1.0 - (1.0 - key[atom]) * (1.0 - p) if atom in key else p
                # col == -2: the predicate occurs nowhere in the pack, it cannot matter
            if weights is None:
                out[i] = self._reference.query(facts)
                stats["fallbacks"] += 1
                self._remember(memo_key, out[i])
                continue
            groups.setdefault(frozenset(key.items()), []).append((i, memo_key, weights))
        jobs, job_members = [], []
        for key, members in groups.items():
            circuit = self._circuit(key)
            if circuit is None:  # past the limits: smaller circuits, then the reference
                self._seen_jobs(key, members, out, jobs, job_members)
                continue
            w = np.zeros((len(members), max(len(self._universe), 1)))
            rows, cols, vals = [], [], []
            for r, (_, _, weights) in enumerate(members):
                rows.extend([r] * len(weights))
                cols.extend(weights)
                vals.extend(weights.values())
            w[rows, cols] = vals
            jobs.append((circuit, w))
            job_members.append(members)
        t0 = time.perf_counter()
        results = evaluate_many(jobs)
        stats["eval_s"] += time.perf_counter() - t0
        for members, values in zip(job_members, results):
            for r, (i, memo_key, _) in enumerate(members):
                out[i] = values[r]
                self._remember(memo_key, values[r])
        stats["states"] += len(batch)
        stats["batches"] += 1
        return out

    def _seen_jobs(self, key, members, out, jobs, job_members) -> None:
        """States whose key's universe circuit is past the limits: one circuit per set of
        universe atoms present (absent atoms are left out, which is what weight 0 means)."""
        by_atoms: dict[tuple[int, ...], list] = {}
        for member in members:
            by_atoms.setdefault(tuple(sorted(member[2])), []).append(member)
        fixed = sorted(key)
        for cols, sub in by_atoms.items():
            atoms = [self._universe[c] for c in cols]
            circuit = None
            if len(cols) < len(self._universe):  # else it is the circuit that failed
                before = self._stats["compilations"]
                circuit = self._circuit(("seen", key, cols), atoms, fixed)
                self._stats["seen_compilations"] += self._stats["compilations"] - before
            if circuit is None:
                if not cols:  # the reference would run the very program that failed
                    cause = self._over_limit.get(("seen", key, cols)) or self._over_limit.get(key)
                    raise RulePackError(f"no exact answer within the compile limits: {cause}",
                                        self.pack.source)
                for i, memo_key, _ in sub:
                    out[i] = self._reference.query(memo_key)
                    self._stats["fallbacks"] += 1
                    self._remember(memo_key, out[i])
                continue
            position = {c: k for k, c in enumerate(cols)}
            w = np.zeros((len(sub), max(len(cols), 1)))
            for r, (_, _, weights) in enumerate(sub):
                for c, p in weights.items():
                    w[r, position[c]] = p
            jobs.append((circuit, w))
            job_members.append(sub)

    def _remember(self, key: tuple[str, ...], value: np.ndarray) -> None:
        if self.max_memo <= 0:
            return
        self._memo[key] = value.copy()
        if len(self._memo) > self.max_memo:
            self._memo.popitem(last=False)

    def query(self, facts: Sequence[str]) -> np.ndarray:
        return self.query_batch([facts])[0]


class DiskCache:
    """Compiled circuits on disk, keyed by rule-pack content, atoms and format: compiling a
    rule pack's circuits is then paid once per machine, not once per trial."""

    FORMAT = 4

    def __init__(self, root: Path):
        self.root = root

    @classmethod
    def default(cls) -> "DiskCache | None":
        path = os.environ.get("DIO_BENCH_CACHE")
        if path == "":
            return None  # DIO_BENCH_CACHE= (empty) turns the disk cache off
        return cls(Path(path) if path else Path.home() / ".cache" / "dio-bench" / "circuits")

    def _path(self, pack: RulePack, atoms: Sequence[str], fixed: Sequence[tuple[str, float]]) -> Path:
        ident = "\n".join([str(self.FORMAT), problog.version.version, pack.sha256, *atoms, "--",
                           *(f"{p!r}::{a}" for a, p in fixed)])
        h = hashlib.sha256(ident.encode()).hexdigest()
        return self.root / h[:2] / f"{h}.npz"

    @staticmethod
    def _digest(path: Path, n_nodes: int, arrays: dict[str, np.ndarray]) -> str:
        """What a cached circuit must carry to be served: the hash of its entry's identity
        (the file name: format, engine version, pack, atoms) and of its contents."""
        h = hashlib.sha256(f"{path.stem}:{int(n_nodes)}".encode())
        for k in Circuit.ARRAYS:
            h.update(np.ascontiguousarray(arrays[k]).tobytes())
        return h.hexdigest()

    @staticmethod
    def _sound(n_nodes: int, arrays: dict[str, np.ndarray]) -> bool:
        """A circuit whose constants are probabilities and whose indices are nodes."""
        const = arrays["const_val"]
        nodes = [arrays[k] for k in ("idx", "outputs", "bounds")]
        return bool(np.all((const >= 0) & (const <= 1))
                    and all(a.size == 0 or (a.min() >= 0 and a.max() <= n_nodes) for a in nodes))

    def load(self, pack: RulePack, atoms: Sequence[str],
             fixed: Sequence[tuple[str, float]]) -> Circuit | None:
        """The cached circuit, verified (its digest, its constants and indices), else None:
        a cache is a folder anyone with access may have written, never trusted as it is."""
        path = self._path(pack, atoms, fixed)
        try:
            with np.load(path, allow_pickle=False) as z:
                if [str(a) for a in z["params"]] != list(atoms):
                    return None
                arrays = {k: z[k] for k in Circuit.ARRAYS}
                n_nodes = int(z["n_nodes"])
                if (str(z["digest"]) != self._digest(path, n_nodes, arrays)
                        or not self._sound(n_nodes, arrays)):
                    return None
                return Circuit(params={atom: k for k, atom in enumerate(atoms)},
                               n_nodes=n_nodes, **arrays)
        except (OSError, KeyError, ValueError, IndexError, TypeError):
            return None  # absent, unreadable or not verified: compile again

    def limit_hit(self, pack: RulePack, atoms: Sequence[str], fixed: Sequence[tuple[str, float]],
                  limits: Limits) -> str | None:
        """The cause, if compiling this circuit exceeded limits at least as generous before."""
        path = self._path(pack, atoms, fixed).with_suffix(".limit.json")
        try:
            seen = json.loads(path.read_text())
            if limits.seconds <= float(seen["seconds"]) and limits.memory_mb <= int(seen["memory_mb"]):
                return f"{seen['cause']} limit ({seen['seconds']:g} s, {seen['memory_mb']} MB)"
        except (OSError, ValueError, KeyError, TypeError):
            pass
        return None

    def mark_limit(self, pack: RulePack, atoms: Sequence[str], fixed: Sequence[tuple[str, float]],
                   cause: str, limits: Limits) -> None:
        """Remember that this circuit exceeded ``limits`` (``cause``: time or memory)."""
        path = self._path(pack, atoms, fixed).with_suffix(".limit.json")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".json")
            with os.fdopen(fd, "w") as f:
                json.dump({"cause": cause, "seconds": limits.seconds,
                           "memory_mb": limits.memory_mb}, f)
            os.replace(tmp, path)
        except OSError:
            pass

    def save(self, pack: RulePack, atoms: Sequence[str], fixed: Sequence[tuple[str, float]],
             c: Circuit) -> None:
        path = self._path(pack, atoms, fixed)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
            arrays = {k: getattr(c, k) for k in Circuit.ARRAYS}
            with os.fdopen(fd, "wb") as f:
                np.savez(f, params=np.array(list(atoms), dtype=str), n_nodes=c.n_nodes,
                         digest=np.array(self._digest(path, c.n_nodes, arrays)), **arrays)
            os.replace(tmp, path)  # atomic: concurrent trials never read half a file
        except OSError:
            pass  # a read-only or full cache only costs compile time
