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

``stats()`` counts memo hits, circuit hits, compilations and fallbacks: nothing is silently
approximated.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import problog.version
from problog import get_evaluatable
from problog.errors import ProbLogError
from problog.evaluator import Semiring
from problog.logic import Term
from problog.program import PrologString

from dio_bench.errors import RulePackError
from dio_bench.oracle.reference import ReferenceEngine
from dio_bench.oracle.rulepack import RulePack, _problog_message, grounding_limit

_ADD, _MUL, _DIV, _COMP = 0, 1, 2, 3  # circuit operations; _COMP is 1 - a
_NOT_PLAIN = ("", 0.0, -3)  # memoised "not a plain ground fact"
_NON_GROUND = re.compile(r"(?:^|[(,\[\s])[A-Z_]")


@dataclass
class Circuit:
    """A flat arithmetic circuit over ``len(params)`` input weights, ``len(outputs)`` labels.

    Inner nodes are n-ary sums and products (chains of ProbLog's binary operations merged, so
    the circuit is shallow), quotients and complements, evaluated level by level: level ``k``
    computes nodes ``out[ob[k]:ob[k+1]]`` of operation ``level_op[k]`` from the operand nodes
    ``idx[ib[k]:ib[k+1]]``, node ``j`` of the level taking operands from ``starts[j]`` on.
    """

    params: dict[str, int]          # canonical atom text -> weight column
    n_nodes: int
    const_idx: np.ndarray
    const_val: np.ndarray
    pos_idx: np.ndarray             # nodes holding a parameter's weight p ...
    pos_col: np.ndarray
    neg_idx: np.ndarray             # ... and nodes holding 1 - p
    neg_col: np.ndarray
    level_op: np.ndarray
    out: np.ndarray
    ob: np.ndarray
    idx: np.ndarray
    ib: np.ndarray
    starts: np.ndarray              # per node of a level, relative to the level's operands
    outputs: np.ndarray             # node per label (constants are nodes too)

    def __post_init__(self) -> None:
        self._levels = [(int(op), self.out[self.ob[k]:self.ob[k + 1]],
                         self.idx[self.ib[k]:self.ib[k + 1]], self.starts[self.ob[k]:self.ob[k + 1]])
                        for k, op in enumerate(self.level_op)]

    ARRAYS = ("const_idx", "const_val", "pos_idx", "pos_col", "neg_idx", "neg_col", "level_op",
              "out", "ob", "idx", "ib", "starts", "outputs")

    def evaluate(self, weights: np.ndarray) -> np.ndarray:
        """``weights[batch, params]`` (probabilities) -> ``[batch, labels]``."""
        w = weights.T
        v = np.empty((self.n_nodes, weights.shape[0]))
        v[self.const_idx] = self.const_val[:, None]
        v[self.pos_idx] = w[self.pos_col]
        v[self.neg_idx] = 1.0 - w[self.neg_col]
        for op, out, idx, starts in self._levels:
            g = v[idx]
            if op == _MUL:
                v[out] = np.multiply.reduceat(g, starts, axis=0)
            elif op == _ADD:
                v[out] = np.add.reduceat(g, starts, axis=0)
            elif op == _DIV:
                v[out] = g[0::2] / g[1::2]
            else:
                v[out] = 1.0 - g
        return v[self.outputs].T

    @property
    def size(self) -> int:
        return self.n_nodes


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
                    fixed: Sequence[tuple[str, float]] = ()) -> Circuit:
    """Ground + compile the pack with ``atoms`` as re-weightable input facts and ``fixed``
    (atom, probability) facts baked in (ProbLog then simplifies them away); trace the circuit."""
    params = {atom: k for k, atom in enumerate(atoms)}
    text = (pack.program_text + "\n"
            + "".join(f"dio_w({k})::{atom}.\n" for atom, k in params.items())
            + "".join(f"{atom}.\n" if p == 1.0 else f"{p!r}::{atom}.\n" for atom, p in fixed)
            + "".join(f"query({label}).\n" for label in pack.labels))
    tracer = _Tracer()
    try:
        with grounding_limit(pack.source):
            sdd = get_evaluatable("sdd").create_from(PrologString(text))
            result = sdd.evaluate(semiring=tracer)
    except ProbLogError as err:
        raise RulePackError(f"compilation failed: {_problog_message(err)}", pack.source) from None
    by_name = {str(term): value for term, value in result.items()}
    outputs = [tracer.node(by_name.get(label, ("k", 0.0))) for label in pack.labels]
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
    level_op, out, idx, starts, ob, ib = [], [], [], [], [0], [0]
    for (_, op), nodes in sorted(groups.items()):
        level_op.append(op)
        k = 0
        for node in nodes:
            out.append(node)
            starts.append(k)
            idx.extend(operands[node])
            k += len(operands[node])
        ob.append(len(out))
        ib.append(len(idx))

    def leaf_arrays(kind: str) -> tuple[np.ndarray, np.ndarray]:
        items = [(n, v) for n, (k, v) in tracer.leaves.items() if k == kind]
        nodes = np.array([n for n, _ in items], dtype=np.int64)
        return nodes, np.array([v for _, v in items], dtype=np.float64 if kind == "c" else np.int64)

    const_idx, const_val = leaf_arrays("c")
    pos_idx, pos_col = leaf_arrays("p")
    neg_idx, neg_col = leaf_arrays("n")
    i64 = lambda x: np.array(x, dtype=np.int64)
    return Circuit(params=params, n_nodes=max(tracer._n, 1), const_idx=const_idx,
                   const_val=const_val, pos_idx=pos_idx, pos_col=pos_col, neg_idx=neg_idx,
                   neg_col=neg_col, level_op=i64(level_op), out=i64(out), ob=i64(ob),
                   idx=i64(idx), ib=i64(ib), starts=i64(starts), outputs=i64(outputs))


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


class CompiledEngine:
    """Same answers as :class:`ReferenceEngine`, at microseconds per state.

    Three layers, each exact: an LRU memo of answers per fact list (an RL agent revisits the
    same local situations constantly), circuits per *key* (the facts outside the declared
    universe) in an LRU cache backed by an on-disk cache, and batched numpy evaluation.
    """

    name = "compiled"

    def __init__(self, pack: RulePack, max_circuits: int = 512, max_memo: int = 65_536,
                 max_parsed: int = 262_144, disk_cache: "DiskCache | None | bool" = True):
        self.pack = pack
        self.max_circuits = max_circuits
        self.max_memo = max_memo
        self.max_parsed = max_parsed
        self._universe = tuple(sorted(pack.inputs))
        self._columns = {atom: k for k, atom in enumerate(self._universe)}
        self._reference = ReferenceEngine(pack)
        self._circuits: OrderedDict[frozenset[str], Circuit] = OrderedDict()
        self._memo: OrderedDict[tuple[str, ...], np.ndarray] = OrderedDict()
        self._parsed: dict[str, tuple[str, float, bool, bool] | None] = {}
        self._disk = DiskCache.default() if disk_cache is True else (disk_cache or None)
        self._stats = {"states": 0, "batches": 0, "memo_hits": 0, "circuit_hits": 0,
                       "disk_hits": 0, "compilations": 0, "fallbacks": 0, "evictions": 0,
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

    def _circuit(self, key: frozenset[tuple[str, float]]) -> Circuit:
        circuit = self._circuits.get(key)
        if circuit is not None:
            self._circuits.move_to_end(key)
            self._stats["circuit_hits"] += 1
            return circuit
        atoms = self._universe
        fixed = sorted(key)
        circuit = self._disk.load(self.pack, atoms, fixed) if self._disk else None
        if circuit is not None:
            self._stats["disk_hits"] += 1
        else:
            t0 = time.perf_counter()
            circuit = compile_circuit(self.pack, atoms, fixed)
            self._stats["compile_s"] += time.perf_counter() - t0
            self._stats["compilations"] += 1
            if self._disk:
                self._disk.save(self.pack, atoms, fixed, circuit)
        self._circuits[key] = circuit
        if len(self._circuits) > self.max_circuits:
            self._circuits.popitem(last=False)
            self._stats["evictions"] += 1
        return circuit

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
        for key, members in groups.items():
            circuit = self._circuit(key)
            t0 = time.perf_counter()
            w = np.zeros((len(members), max(len(self._universe), 1)))
            rows, cols, vals = [], [], []
            for r, (_, _, weights) in enumerate(members):
                rows.extend([r] * len(weights))
                cols.extend(weights)
                vals.extend(weights.values())
            w[rows, cols] = vals
            values = circuit.evaluate(w)
            stats["eval_s"] += time.perf_counter() - t0
            for r, (i, memo_key, _) in enumerate(members):
                out[i] = values[r]
                self._remember(memo_key, values[r])
        stats["states"] += len(batch)
        stats["batches"] += 1
        return out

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

    FORMAT = 2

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

    def load(self, pack: RulePack, atoms: Sequence[str],
             fixed: Sequence[tuple[str, float]]) -> Circuit | None:
        path = self._path(pack, atoms, fixed)
        try:
            with np.load(path, allow_pickle=False) as z:
                if [str(a) for a in z["params"]] != list(atoms):
                    return None
                return Circuit(params={atom: k for k, atom in enumerate(atoms)},
                               n_nodes=int(z["n_nodes"]), **{k: z[k] for k in Circuit.ARRAYS})
        except (OSError, KeyError, ValueError):
            return None  # absent or unreadable: compile again

    def save(self, pack: RulePack, atoms: Sequence[str], fixed: Sequence[tuple[str, float]],
             c: Circuit) -> None:
        path = self._path(pack, atoms, fixed)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
            with os.fdopen(fd, "wb") as f:
                np.savez(f, params=np.array(list(atoms), dtype=str), n_nodes=c.n_nodes,
                         **{k: getattr(c, k) for k in Circuit.ARRAYS})
            os.replace(tmp, path)  # atomic: concurrent trials never read half a file
        except OSError:
            pass  # a read-only or full cache only costs compile time
