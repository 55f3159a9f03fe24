"""Compiled engine: ground and compile once, then answer whole batches with numpy.

How it stays exact: the input facts are compiled as probabilistic facts whose probabilities are
placeholders, and ProbLog's own SDD evaluation is run once with a *tracing* semiring, which
records every sum, product, complement and normalisation ProbLog performs (smoothing and
annotated-disjunction constraints included) as a flat arithmetic circuit. Evaluating that
circuit with the real weights of a batch is then a handful of vectorised numpy operations per
circuit level. A fact that is absent gets weight 0, one asserted plainly weight 1.

Which circuit answers a query: the facts are split into atoms of the rule pack's declared
universe (``dio_input/1``: re-weightable, absent ones weigh 0) and the rest, the *key*. One
circuit is compiled per key, over universe + key atoms, and kept in a bounded LRU cache (and on
disk). Without a declared universe the key is the whole fact set (its *shape*). Facts whose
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
_NON_GROUND = re.compile(r"(?:^|[(,\[\s])[A-Z_]")


@dataclass
class Circuit:
    """A flat arithmetic circuit over ``len(params)`` input weights, ``len(outputs)`` labels."""

    params: dict[str, int]          # canonical atom text -> weight column
    n_nodes: int
    const_idx: np.ndarray
    const_val: np.ndarray
    pos_idx: np.ndarray             # nodes holding a parameter's weight p ...
    pos_col: np.ndarray
    neg_idx: np.ndarray             # ... and nodes holding 1 - p
    neg_col: np.ndarray
    levels: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]  # (op, out, a, b)
    outputs: np.ndarray             # node per label (constants are nodes too)

    def evaluate(self, weights: np.ndarray) -> np.ndarray:
        """``weights[batch, params]`` (probabilities) -> ``[batch, labels]``."""
        w = weights.T
        v = np.empty((self.n_nodes, weights.shape[0]))
        v[self.const_idx] = self.const_val[:, None]
        v[self.pos_idx] = w[self.pos_col]
        v[self.neg_idx] = 1.0 - w[self.neg_col]
        for op, out, a, b in self.levels:
            if op == _MUL:
                v[out] = v[a] * v[b]
            elif op == _ADD:
                v[out] = v[a] + v[b]
            elif op == _DIV:
                v[out] = v[a] / v[b]
            else:
                v[out] = 1.0 - v[a]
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


def compile_circuit(pack: RulePack, atoms: Sequence[str]) -> Circuit:
    """Ground + compile the pack with ``atoms`` as re-weightable input facts; trace the circuit."""
    params = {atom: k for k, atom in enumerate(atoms)}
    text = (pack.program_text + "\n"
            + "".join(f"dio_w({k})::{atom}.\n" for atom, k in params.items())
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
    depth = np.zeros(tracer._n, dtype=np.int64)
    for node, _op, a, b in tracer.ops:  # ops are created after their operands: topological
        depth[node] = 1 + max(depth[a], depth[b])
    groups: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
    for node, op, a, b in tracer.ops:
        groups.setdefault((int(depth[node]), op), []).append((node, a, b))
    levels = []
    for (_, op), rows in sorted(groups.items()):
        arr = np.array(rows, dtype=np.int64)
        levels.append((op, arr[:, 0], arr[:, 1], arr[:, 2]))

    def leaf_arrays(kind: str) -> tuple[np.ndarray, np.ndarray]:
        items = [(n, v) for n, (k, v) in tracer.leaves.items() if k == kind]
        idx = np.array([n for n, _ in items], dtype=np.int64)
        return idx, np.array([v for _, v in items], dtype=np.float64 if kind == "c" else np.int64)

    const_idx, const_val = leaf_arrays("c")
    pos_idx, pos_col = leaf_arrays("p")
    neg_idx, neg_col = leaf_arrays("n")
    return Circuit(params=params, n_nodes=max(tracer._n, 1), const_idx=const_idx,
                   const_val=const_val, pos_idx=pos_idx, pos_col=pos_col, neg_idx=neg_idx,
                   neg_col=neg_col, levels=levels, outputs=np.array(outputs, dtype=np.int64))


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
                 disk_cache: "DiskCache | None | bool" = True):
        self.pack = pack
        self.max_circuits = max_circuits
        self.max_memo = max_memo
        self._universe = frozenset(pack.inputs)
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

    def _parse(self, fact: str) -> tuple[str, float, bool, bool] | None:
        """(atom, probability, relevant, in universe), cached per fact string."""
        parsed = self._parsed.get(fact, False)
        if parsed is False:
            p = parse_fact(fact)
            if p is not None:
                atom, prob, sig = p
                mentioned = self.pack.mentioned
                p = (atom, prob, mentioned is None or sig in mentioned, atom in self._universe)
            if len(self._parsed) >= 4 * self.max_memo:
                self._parsed.clear()
            self._parsed[fact] = parsed = p
        return parsed  # type: ignore[return-value]

    def _circuit(self, key: frozenset[str]) -> Circuit:
        circuit = self._circuits.get(key)
        if circuit is not None:
            self._circuits.move_to_end(key)
            self._stats["circuit_hits"] += 1
            return circuit
        atoms = sorted(self._universe | key)
        circuit = self._disk.load(self.pack, atoms) if self._disk else None
        if circuit is not None:
            self._stats["disk_hits"] += 1
        else:
            t0 = time.perf_counter()
            circuit = compile_circuit(self.pack, atoms)
            self._stats["compile_s"] += time.perf_counter() - t0
            self._stats["compilations"] += 1
            if self._disk:
                self._disk.save(self.pack, atoms, circuit)
        self._circuits[key] = circuit
        if len(self._circuits) > self.max_circuits:
            self._circuits.popitem(last=False)
            self._stats["evictions"] += 1
        return circuit

    def query_batch(self, batch: Sequence[Sequence[str]]) -> np.ndarray:
        """``[batch, labels]`` probabilities, columns in label declaration order."""
        out = np.empty((len(batch), len(self.pack.labels)))
        groups: dict[frozenset[str], list[tuple[int, tuple[str, ...], dict[str, float]]]] = {}
        memo = self._memo
        for i, facts in enumerate(batch):
            memo_key = tuple(facts)
            hit = memo.get(memo_key)
            if hit is not None:
                memo.move_to_end(memo_key)
                out[i] = hit
                self._stats["memo_hits"] += 1
                continue
            atoms: dict[str, float] | None = {}
            key = []
            for fact in facts:
                parsed = self._parse(fact)
                if parsed is None:
                    atoms = None
                    break
                atom, p, relevant, universal = parsed
                if not relevant:
                    continue  # its predicate occurs nowhere in the pack: it cannot matter
                # the same atom asserted twice: independent facts, P = 1 - prod(1 - p)
                atoms[atom] = 1.0 - (1.0 - atoms[atom]) * (1.0 - p) if atom in atoms else p
                if not universal:
                    key.append(atom)
            if atoms is None:
                out[i] = self._reference.query(facts)
                self._stats["fallbacks"] += 1
                self._remember(memo_key, out[i])
                continue
            groups.setdefault(frozenset(key), []).append((i, memo_key, atoms))
        for key, members in groups.items():
            circuit = self._circuit(key)
            t0 = time.perf_counter()
            w = np.zeros((len(members), max(len(circuit.params), 1)))
            params = circuit.params
            for r, (_, _, atoms) in enumerate(members):
                for atom, p in atoms.items():
                    w[r, params[atom]] = p
            values = circuit.evaluate(w)
            self._stats["eval_s"] += time.perf_counter() - t0
            for r, (i, memo_key, _) in enumerate(members):
                out[i] = values[r]
                self._remember(memo_key, values[r])
        self._stats["states"] += len(batch)
        self._stats["batches"] += 1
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

    FORMAT = 1

    def __init__(self, root: Path):
        self.root = root

    @classmethod
    def default(cls) -> "DiskCache | None":
        path = os.environ.get("DIO_BENCH_CACHE")
        if path == "":
            return None  # DIO_BENCH_CACHE= (empty) turns the disk cache off
        return cls(Path(path) if path else Path.home() / ".cache" / "dio-bench" / "circuits")

    def _path(self, pack: RulePack, atoms: Sequence[str]) -> Path:
        h = hashlib.sha256(f"{self.FORMAT}\n{problog.version.version}\n{pack.sha256}\n"
                           .encode() + "\n".join(atoms).encode()).hexdigest()
        return self.root / h[:2] / f"{h}.npz"

    def load(self, pack: RulePack, atoms: Sequence[str]) -> Circuit | None:
        path = self._path(pack, atoms)
        try:
            with np.load(path, allow_pickle=False) as z:
                params = [str(a) for a in z["params"]]
                if params != list(atoms):
                    return None
                bounds = z["level_bounds"]
                ops, out, a, b = z["level_op"], z["out"], z["a"], z["b"]
                levels = [(int(ops[k]), out[bounds[k]:bounds[k + 1]], a[bounds[k]:bounds[k + 1]],
                           b[bounds[k]:bounds[k + 1]]) for k in range(len(ops))]
                return Circuit(params={atom: k for k, atom in enumerate(params)},
                               n_nodes=int(z["n_nodes"]), const_idx=z["const_idx"],
                               const_val=z["const_val"], pos_idx=z["pos_idx"], pos_col=z["pos_col"],
                               neg_idx=z["neg_idx"], neg_col=z["neg_col"], levels=levels,
                               outputs=z["outputs"])
        except (OSError, KeyError, ValueError):
            return None  # absent or unreadable: compile again

    def save(self, pack: RulePack, atoms: Sequence[str], c: Circuit) -> None:
        path = self._path(pack, atoms)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            bounds = np.cumsum([0] + [len(lv[1]) for lv in c.levels])
            cat = (lambda i: np.concatenate([lv[i] for lv in c.levels]) if c.levels
                   else np.zeros(0, dtype=np.int64))
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
            with os.fdopen(fd, "wb") as f:
                np.savez(f, params=np.array(atoms, dtype=str), n_nodes=c.n_nodes,
                         const_idx=c.const_idx, const_val=c.const_val, pos_idx=c.pos_idx,
                         pos_col=c.pos_col, neg_idx=c.neg_idx, neg_col=c.neg_col,
                         level_op=np.array([lv[0] for lv in c.levels], dtype=np.int64),
                         level_bounds=bounds, out=cat(1), a=cat(2), b=cat(3), outputs=c.outputs)
            os.replace(tmp, path)  # atomic: concurrent trials never read half a file
        except OSError:
            pass  # a read-only or full cache only costs compile time
