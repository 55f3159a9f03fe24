"""Compiled engine: ground and compile once, then answer whole batches with numpy.

How it stays exact: the input facts are compiled as probabilistic facts whose probabilities are
placeholders, and ProbLog's own SDD evaluation is run once with a *tracing* semiring, which
records every sum, product, complement and normalisation ProbLog performs (smoothing and
annotated-disjunction constraints included) as a flat arithmetic circuit. Evaluating that
circuit with the real weights of a batch is then plain arithmetic, node by node. A fact that
is absent gets weight 0, one asserted plainly weight 1.

Which circuit answers a query: the facts are split into atoms of the rule pack's declared
universe (``dio_input/1``: re-weightable, absent ones weigh 0) and the rest, the *key* (atoms
with their probabilities). One circuit is compiled per key, with the universe atoms as weights
and the key facts baked in, and kept in a bounded LRU cache (and on disk). Without a declared
universe the key is the whole fact set. Facts whose
predicate the pack never mentions are dropped (they cannot change any label); facts that are
not plain ground facts (rules, disjunctions) go to the reference engine.

Evaluation is one call of a compiled interpreter (numba) per batch, over every circuit its
states need, whatever their number: a batch whose states have many keys costs what its nodes
cost, not a numpy call per circuit level. The states of one circuit structure are computed
side by side (each node's operation one vectorised loop over up to 64 states); each state's
sums and products still accumulate left to right, so an answer does not depend on which other
states share its batch. A product that only sums use is computed inside each of them (a sum of
products, most of an SDD's circuit), with the same roundings in the same order: the answers
are the same bits as the circuit's node by node. Nodes are computed depth first and their
rows reused, so the block of values stays in the cache. In a large circuit, a node of a few
universe atoms that a larger node reads is looked up in a table of its 2^k values for the
states whose atoms are plainly present or absent (:func:`tabulate`; the table computed by the
same operations, so the same bits), and the nodes below it are not computed; a state with a
probabilistic atom is computed in full. A key met again reuses the circuits
it was answered from (its *plan*), without looking them up. Around the interpreter, a batch
costs a dictionary lookup per fact: a fact met is parsed once to an id, a compiled kernel lays
the ids out into weights and key facts, and the entries are gathered from a table of plans.

Every compilation runs in a bounded worker process (:mod:`dio_bench.oracle.bounded`: a time
and a memory limit, in any thread). Past a limit the engine falls back, exactly, first to one
circuit per group of labels (those that reach the same key predicates), compiled with the
annotated disjunctions as independent coins (:mod:`dio_bench.oracle.rewrite`) and the vtree's
leaves ordered by input atom (:func:`input_anchored_order`) and minimised; then to circuits
over only the atoms each state has, then to the reference engine.
A circuit of only one state's facts (no declared universe, or past the limits) is compiled
the second time it is needed: the first time the reference engine answers, so that no path is
slower than the reference on states it has not met.

``stats()`` counts memo hits, circuit hits, compilations, limits hit and fallbacks: nothing is
silently approximated.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import tempfile
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from itertools import chain, repeat
from pathlib import Path
from typing import NamedTuple, Sequence

import numba
import numpy as np
import problog.version
from problog import get_evaluatable
from problog.dd_formula import build_dd
from problog.evaluator import Semiring
from problog.formula import LogicDAG, LogicFormula
from problog.logic import Term
from problog.program import PrologString
from problog.sdd_formula import SDD, SDDManager
from pysdd.sdd import SddManager, Vtree

from dio_bench.errors import RulePackError
from dio_bench.oracle import bounded
from dio_bench.oracle.bounded import LimitExceeded, Limits, WorkerError
from dio_bench.oracle.reference import ReferenceEngine
from dio_bench.oracle.rewrite import coins_program
from dio_bench.oracle.rulepack import RulePack

_ADD, _MUL, _DIV, _COMP = 0, 1, 2, 3  # circuit operations; _COMP is 1 - a
_SOP = 4  # the interpreter's sum of products (:func:`_fuse`)
#: what :meth:`CompiledEngine._circuit` returns for a circuit not worth compiling yet
DEFERRED = object()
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
    So node order is topological. ``schedule`` (derived, not stored) is what the interpreter
    (:class:`Library`) computes: the inner nodes that a label needs, depth first, with each
    product that only sums use computed inside each of them (:func:`_fuse`).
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
        self.structure = hashlib.sha1(b"".join(
            np.ascontiguousarray(a, dtype=np.int64).tobytes() for a in (
                [self.n_nodes, len(self.const_val), len(self.pos_col), len(self.neg_col)],
                self.level_op, self.bounds, self.idx, self.ib, self.starts, self.outputs))).digest()

    @functools.cached_property
    def schedule(self) -> "Schedule":
        """What the interpreter computes (:func:`_fuse`), derived when first needed: the
        compile worker, which only traces circuits, never needs it, nor does a circuit whose
        structure the library already has."""
        first = self._leaf_ranges[2]
        # per inner node (in node order, which is topological): its operation and the range
        # of its operands in idx
        n_inner = int(self.bounds[-1]) - first if len(self.level_op) else 0
        node_op = np.empty(n_inner, dtype=np.int64)
        node_lo = np.empty(n_inner, dtype=np.int64)
        node_hi = np.empty(n_inner, dtype=np.int64)
        for k, op in enumerate(self.level_op):
            lo, hi = int(self.bounds[k]) - first, int(self.bounds[k + 1]) - first
            node_op[lo:hi] = op
            node_lo[lo:hi] = self.ib[k] + self.starts[lo:hi]
            node_hi[lo:hi - 1] = node_lo[lo + 1:hi]
            if hi > lo:
                node_hi[hi - 1] = self.ib[k + 1]
        return _fuse(first, node_op, node_lo, node_hi, self.idx, self.outputs, self.n_nodes)

    @functools.cached_property
    def tabulated(self) -> "Tabulated | None":
        """The circuit with its small parts looked up (:func:`tabulate`), or None."""
        return tabulate(self)

    def evaluate(self, weights: np.ndarray) -> np.ndarray:
        """``weights[batch, params]`` (probabilities) -> ``[batch, labels]``."""
        library = Library()
        slot = library.slot(self)
        n = weights.shape[0]
        out = np.empty((n, len(self.outputs)))
        library.evaluate(weights.reshape(n, -1), [slot] * n, range(n), range(n), None, out)
        return out


class Schedule(NamedTuple):
    """What the interpreter computes of a circuit, in order: node ``k`` of the schedule writes
    value row ``dst[k]``, operation ``op[k]`` over the rows ``operands[lo[k]:hi[k]]``; the
    labels are rows ``outputs``. The leaves keep rows ``0 .. leaves - 1`` (their node numbers);
    a node's row is reused once its last reader is computed, and is never one of its own
    operands. ``n_rows`` in all: a fused product or a node no label needs has none."""

    op: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    operands: np.ndarray
    outputs: np.ndarray
    dst: np.ndarray
    n_rows: int


def _fuse(first: int, node_op: np.ndarray, node_lo: np.ndarray, node_hi: np.ndarray,
          idx: np.ndarray, outputs: np.ndarray, n_nodes: int) -> Schedule:
    """The interpreter's schedule of a circuit: per node computed, its operation, operand
    range and destination row, and the operands. A binary product that only sums use is
    computed inside each of them (a *sum of products*, :data:`_SOP`: operands in pairs, the
    second -1 for a plain term), with the same roundings in the same order: an SDD's
    circuit is mostly such sums, and each fused product saves a node's pass over the states.
    A node no label needs (ProbLog's evaluation traces some) is not computed. The nodes are
    computed depth first (:func:`_depth_first`), and a row is reused once its value is read
    for the last time (:func:`_reuse_rows`): the interpreter's block of values stays small
    enough for the processor's cache."""
    arity = node_hi - node_lo
    owner = np.repeat(np.arange(len(node_op)), arity)  # per operand position: its node
    operand = idx[:node_hi[-1]] if len(node_op) else idx[:0]  # (node order: contiguous)
    dead = ~_live(first, node_lo, node_hi, idx, outputs, n_nodes)[first:first + len(node_op)]
    live = ~dead[owner]
    owner, operand = owner[live], operand[live]  # the operands of the nodes a label needs
    in_sum = node_op[owner] == _ADD
    # a product's uses other than as a term of a sum (an output is computed as a node of its
    # own): with none, it is computed inside every sum that uses it, and needs no row
    other_uses = np.bincount(operand[~in_sum], minlength=n_nodes)
    other_uses[outputs] += 1
    inner = operand - first
    fusable = np.zeros(len(operand), dtype=bool)
    candidate = inner >= 0
    fusable[candidate] = ((node_op[inner[candidate]] == _MUL) & (arity[inner[candidate]] == 2)
                          & (other_uses[operand[candidate]] == 0))
    fusable &= in_sum
    absorbed = np.zeros(len(node_op), dtype=bool)
    absorbed[inner[fusable]] = True
    op = node_op.copy()
    op[np.unique(owner[fusable])] = _SOP
    kept = np.flatnonzero(~absorbed & ~dead)
    # the operands of the nodes kept: a pair per operand of a sum of products (the fused
    # product's two operands, or the operand and -1), the operand itself otherwise
    at = ~absorbed[owner]
    owner, operand, inner, fusable = owner[at], operand[at], inner[at], fusable[at]
    pairs = op[owner] == _SOP
    width = np.where(pairs, 2, 1)
    start = np.cumsum(width) - width
    out = np.empty(int(width.sum()), dtype=np.int64)
    out[start] = operand
    out[start[pairs] + 1] = -1
    fused_lo = node_lo[inner[fusable]]
    out[start[fusable]] = idx[fused_lo]
    out[start[fusable] + 1] = idx[fused_lo + 1]
    per_node = np.bincount(np.searchsorted(kept, owner), weights=width,
                           minlength=len(kept)).astype(np.int64)
    hi = np.cumsum(per_node)
    # the nodes computed, numbered first + k in this (level) order
    number = np.arange(n_nodes, dtype=np.int64)
    number[kept + first] = first + np.arange(len(kept))
    out[out >= 0] = number[out[out >= 0]]
    return _depth_first_schedule(first, op[kept], hi - per_node, hi, out, number[outputs])


def _depth_first_schedule(first: int, op: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          operands: np.ndarray, outputs: np.ndarray) -> Schedule:
    """A schedule of the nodes ``first + k`` (operation ``op[k]``, operands
    ``operands[lo[k]:hi[k]]``, in a topological order) computed in :func:`_depth_first`'s
    order, with rows reused (:func:`_reuse_rows`)."""
    return _ordered_schedule(first, _depth_first(first, lo, hi, operands, outputs), op, lo, hi,
                             operands, outputs)


def _ordered_schedule(first: int, order: np.ndarray, op: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray, operands: np.ndarray, outputs: np.ndarray) -> Schedule:
    """The schedule of the nodes ``first + k`` computed in ``order``, with rows reused."""
    n_operands = (hi - lo)[order]
    new_hi = np.cumsum(n_operands)
    new_lo = new_hi - n_operands
    operands = operands[np.repeat(lo[order] - new_lo, n_operands) + np.arange(len(operands))]
    outputs = outputs.copy()
    dst = np.empty(len(order), dtype=np.int64)
    n_rows = _reuse_rows(first, order, new_lo, new_hi, operands, outputs, dst)
    return Schedule(op[order], new_lo, new_hi, operands, outputs, dst, n_rows)


@numba.njit(cache=True)
def _depth_first(first, lo, hi, operands, outputs):  # pragma: no cover (compiled)
    """An order of a schedule's nodes (node ``k``: row ``first + k``, in topological order)
    that keeps few values alive at a time: depth first from the outputs, each node's operands
    the most demanding first (Sethi and Ullman's rule; on a circuit whose nodes are shared, a
    heuristic). Topological too; a node no output reaches (none, in a schedule) goes last."""
    n = lo.shape[0]
    need = np.ones(n, dtype=np.int64)  # about how many values computing a node keeps alive
    kid_lo = np.zeros(n + 1, dtype=np.int64)
    kids = np.empty(operands.shape[0], dtype=np.int64)
    m = 0
    for k in range(n):
        start = m
        for q in range(lo[k], hi[k]):
            if operands[q] >= first:
                kids[m] = operands[q] - first
                m += 1
        for i in range(start + 1, m):  # by need, the most first (an insertion sort, stable)
            c, j = kids[i], i
            while j > start and need[kids[j - 1]] < need[c]:
                kids[j] = kids[j - 1]
                j -= 1
            kids[j] = c
        for i in range(m - start):
            need[k] = max(need[k], need[kids[start + i]] + i)
        kid_lo[k + 1] = m
    seen = np.zeros(n, dtype=np.bool_)
    order = np.empty(n, dtype=np.int64)
    count = 0
    stack = np.empty(n, dtype=np.int64)  # nodes, and the next operand of each
    at = np.empty(n, dtype=np.int64)
    for o in outputs:
        if o < first or seen[o - first]:
            continue
        top = 0
        stack[0], at[0] = o - first, kid_lo[o - first]
        seen[o - first] = True
        while top >= 0:
            k, q = stack[top], at[top]
            if q < kid_lo[k + 1]:
                at[top] = q + 1
                c = kids[q]
                if not seen[c]:
                    seen[c] = True
                    top += 1
                    stack[top], at[top] = c, kid_lo[c]
            else:
                order[count] = k
                count += 1
                top -= 1
    for k in range(n):
        if not seen[k]:
            order[count] = k
            count += 1
    return order


@numba.njit(cache=True)
def _reuse_rows(first, order, lo, hi, operands, outputs, dst):  # pragma: no cover (compiled)
    """Rows for a schedule's nodes, computed in ``order`` (the ``k``-th is node
    ``first + order[k]``, its operands ``operands[lo[k]:hi[k]]``; node numbers in ``operands``
    and ``outputs`` are rewritten to rows in place): a node's row is freed once its last reader
    is computed, and reused (the most recently freed first, still in the cache). A node's row
    is taken before its operands' rows are freed, so it is none of them; an output's is never
    freed. Fills ``dst`` (each node's row); returns the number of rows."""
    n = lo.shape[0]
    last = np.full(first + n, -1, dtype=np.int64)  # per inner node: the k that reads it last
    for k in range(n):
        for q in range(lo[k], hi[k]):
            if operands[q] >= first:
                last[operands[q]] = k
    for o in outputs:
        last[o] = n
    row = np.arange(first + n)
    free = np.empty(n + 1, dtype=np.int64)
    n_free = 0
    top = first
    for k in range(n):
        if n_free > 0:
            n_free -= 1
            dst[k] = free[n_free]
        else:
            dst[k] = top
            top += 1
        for q in range(lo[k], hi[k]):
            r = operands[q]
            if r >= 0:
                operands[q] = row[r]
                if r >= first and last[r] == k:
                    last[r] = -2  # (freed once, if read twice)
                    free[n_free] = row[r]
                    n_free += 1
        row[first + order[k]] = dst[k]
    for i in range(outputs.shape[0]):
        outputs[i] = row[outputs[i]]
    return top


@numba.njit(cache=True)
def _live(first, node_lo, node_hi, idx, outputs, n_nodes):  # pragma: no cover (compiled)
    """Per node: does a label need it (inner node ``k`` is node ``first + k``, its operands
    ``idx[node_lo[k]:node_hi[k]]``, node order topological)?"""
    live = np.zeros(n_nodes, dtype=np.bool_)
    for o in outputs:
        live[o] = True
    for k in range(node_lo.shape[0] - 1, -1, -1):
        if live[first + k]:
            for q in range(node_lo[k], node_hi[k]):
                live[idx[q]] = True
    return live


# Tables: a circuit's cell-sized parts looked up instead of computed. Where a state's universe
# atoms are plainly present or absent (weights 0 and 1, what an adapter's facts are), a node
# whose inputs are a few atoms takes one of 2^k values; a node of at most _TABLE_BITS atoms that
# a larger node reads is computed once per assignment when the circuit is registered (by the
# interpreter itself, :func:`_node_values`: the same bits) and looked up per state, and the
# small nodes below it are not computed at all. On movers_jam.pl's circuit, whose nodes of at
# most 4 atoms (one cell's movers) hold 0.44 of its operands, that is most of the saving.
_TABLE, _CODE = 5, 6  # the interpreter's table lookup and its index (a sum of bits times 2^i)
_TABLE_BITS = 4
#: a circuit is given tables only when they save at least this share of its operands and it
#: has at least this many (a small circuit's tables would cost what they save)
_TABLE_SAVING, _TABLE_MIN_OPERANDS = 0.25, 4096


class Tabulated(NamedTuple):
    """A circuit's schedule with its small parts looked up (:func:`tabulate`): leaves as the
    circuit's; node ``k`` of ``schedule`` with ``aux[k]`` the offset of its table in
    ``tables`` (a :data:`_TABLE` node, whose one operand is its :data:`_CODE` index); usable
    on a state only where its weights on ``columns`` are 0 or 1."""

    schedule: Schedule
    aux: np.ndarray
    tables: np.ndarray
    columns: np.ndarray
    const_val: np.ndarray
    pos_col: np.ndarray
    neg_col: np.ndarray
    outputs: np.ndarray
    structure: bytes


def _as_nodes(first: int, s: Schedule) -> tuple[np.ndarray, np.ndarray]:
    """A schedule's operands and outputs as nodes instead of rows: a leaf keeps its number,
    the row of ones stays -1, an inner node's row becomes ``first + k`` (``k``: the schedule
    node that last wrote that row before the read)."""
    writer = np.arange(first + s.n_rows + 1)  # a leaf's row is its number
    operands = s.operands.copy()
    for k in range(len(s.op)):
        for q in range(s.lo[k], s.hi[k]):
            if operands[q] >= first:
                operands[q] = writer[operands[q]]
        writer[s.dst[k]] = first + k
    return operands, writer[s.outputs]


def _node_values(circuit: "Circuit", operands: np.ndarray, nodes: np.ndarray,
                 weights: np.ndarray) -> np.ndarray:
    """``[rows of weights, nodes]``: the values of ``circuit``'s schedule nodes ``nodes``
    (numbered as :func:`_as_nodes` numbers them, ``operands`` its result) on ``weights``,
    computed by the interpreter itself: a schedule of the same nodes that outputs those. (A
    :class:`Tabulated` without tables is such a schedule with the circuit's leaves.)"""
    s = circuit.schedule
    first = len(circuit.const_val) + len(circuit.pos_col) + len(circuit.neg_col)
    schedule = _depth_first_schedule(first, s.op, s.lo, s.hi, operands, nodes)
    view = Tabulated(schedule, np.zeros(len(schedule.op), dtype=np.int64), np.zeros(0),
                     np.zeros(0, dtype=np.int64), circuit.const_val, circuit.pos_col,
                     circuit.neg_col, nodes, circuit.structure + b"nodes")
    library = Library(tables=False)
    n = len(weights)
    out = np.empty((n, len(nodes)))
    library.evaluate(weights, [library.slot(view)] * n, range(n), range(n), None, out)
    return out


def tabulate(circuit: "Circuit") -> Tabulated | None:
    """``circuit`` with its nodes of at most :data:`_TABLE_BITS` universe atoms that a larger
    node (or a label) reads looked up, or None where that would not save enough."""
    s = circuit.schedule
    width = s.hi - s.lo
    total = int(width.sum())
    if total < _TABLE_MIN_OPERANDS:
        return None
    n_const, n_pos = len(circuit.const_val), len(circuit.pos_col)
    first = n_const + n_pos + len(circuit.neg_col)
    leaf_col = np.concatenate([np.full(n_const, -1), circuit.pos_col, circuit.neg_col])
    operands, outputs = _as_nodes(first, s)
    n = len(s.op)
    scope: list[int] = [0] * (first + n)  # a bit per weight column
    for a in range(n_const, first):
        scope[a] = 1 << int(leaf_col[a])
    for k in range(n):
        m = 0
        for x in operands[s.lo[k]:s.hi[k]]:
            if x >= 0:
                m |= scope[x]
        scope[first + k] = m
    bits = np.array([bin(m).count("1") for m in scope[first:]])
    small = (bits >= 1) & (bits <= _TABLE_BITS)
    # the small nodes a larger node or a label reads: looked up; the other small nodes: gone
    looked = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(~small):
        for x in operands[s.lo[k]:s.hi[k]]:
            if x >= first and small[x - first]:
                looked[x - first] = True
    looked[[o - first for o in outputs if o >= first and small[o - first]]] = True
    scopes = sorted({scope[first + k] for k in np.flatnonzero(looked)})
    if not scopes:
        return None
    saved = int(width[small].sum()) - int(looked.sum()) - sum(bin(m).count("1") for m in scopes)
    if saved < _TABLE_SAVING * total:
        return None
    # each scope's index: one leaf per column (its p leaf where it has one), bit i for the
    # i-th column, the bit being that leaf's value (w for a p leaf, 1 - w for a 1 - p leaf);
    # a row of weights per scope and assignment of its columns (the others 0: no looked-up
    # node of the scope reads them)
    leaf_of = {}
    for a in range(first - 1, n_const - 1, -1):  # (p leaves last: they win)
        leaf_of[int(leaf_col[a])] = a
    code_leaves, weights = {}, []
    for m in scopes:
        cols = [c for c in range(m.bit_length()) if m >> c & 1]
        code_leaves[m] = [leaf_of[c] for c in cols]
        for j in range(1 << len(cols)):
            w = np.zeros(len(circuit.params))
            for i, c in enumerate(cols):
                bit = (j >> i) & 1
                w[c] = bit if leaf_of[c] < n_const + n_pos else 1 - bit
            weights.append(w)
    looked_nodes = np.flatnonzero(looked)
    values = _node_values(circuit, operands, first + looked_nodes, np.array(weights))
    tables, aux_of, row = [], {}, 0
    for m in scopes:
        size = 1 << bin(m).count("1")
        for i, k in enumerate(looked_nodes.tolist()):
            if scope[first + k] == m:
                aux_of[k] = sum(len(t) for t in tables)
                tables.append(values[row:row + size, i])
        row += size
    # the new nodes: one index per scope, then the schedule's nodes in order, a looked-up one
    # reading its index, a small one gone
    new_op, new_ops, new_aux, number = [], [], [], {}
    code_node = {}
    for m in scopes:
        code_node[m] = first + len(new_op)
        new_op.append(_CODE), new_ops.append(code_leaves[m]), new_aux.append(0)
    for k in range(n):
        if looked[k]:
            number[first + k] = first + len(new_op)
            new_op.append(_TABLE), new_ops.append([code_node[scope[first + k]]])
            new_aux.append(aux_of[k])
        elif not small[k]:
            number[first + k] = first + len(new_op)
            new_op.append(int(s.op[k]))
            new_ops.append([int(number.get(x, x)) for x in operands[s.lo[k]:s.hi[k]]])
            new_aux.append(0)
    i64 = lambda x: np.array(x, dtype=np.int64)  # noqa: E731
    per = i64([len(o) for o in new_ops])
    hi = np.cumsum(per)
    flat = i64([x for o in new_ops for x in o])
    outs = i64([number.get(int(o), int(o)) for o in outputs])
    order = _depth_first(first, hi - per, hi, flat, outs)
    schedule = _ordered_schedule(first, order, i64(new_op), hi - per, hi, flat, outs)
    table_data = np.concatenate(tables)
    return Tabulated(schedule, i64(new_aux)[order], table_data,
                     i64(sorted({c for m in scopes for c in range(m.bit_length()) if m >> c & 1})),
                     circuit.const_val, circuit.pos_col, circuit.neg_col, circuit.outputs,
                     hashlib.sha1(circuit.structure + b"tables" + b"".join(
                         np.ascontiguousarray(a).tobytes() for a in (
                             circuit.pos_col, circuit.neg_col, table_data))).digest())


def evaluate_many(jobs: Sequence[tuple[Circuit, np.ndarray]]) -> list[np.ndarray]:
    """Evaluate several (circuit, weights) jobs."""
    return [circuit.evaluate(weights) for circuit, weights in jobs]


@numba.njit(cache=True, nogil=True)
def _layout(ids, counts, fact_cols, fact_probs, width):  # pragma: no cover (compiled)
    """A batch's facts (``ids``, ``counts[s]`` of state ``s``, in order) -> ``(plain,
    weights, present, key_ids, per_row, per)``: which states are plain ground facts (a fact
    of column -3 is not); per plain state (a row), its universe atoms' weights and presence
    (an atom given twice: two independent facts, P = 1 - (1 - p1)(1 - p2), in fact order),
    and its key facts' ids (``per_row[r]`` of row ``r``, in order); ``per``: the number of
    key facts every row has, -1 if rows differ. Column -2 (a predicate the pack never
    mentions) is skipped."""
    n = counts.shape[0]
    plain = np.ones(n, dtype=np.bool_)
    j = 0
    for s in range(n):
        for _ in range(counts[s]):
            if fact_cols[ids[j]] == -3:
                plain[s] = False
            j += 1
    n_rows = int(plain.sum())
    weights = np.zeros((n_rows, width))
    present = np.zeros((n_rows, width), dtype=np.bool_)
    key_ids = np.empty(ids.shape[0], dtype=np.int64)
    per_row = np.zeros(n_rows, dtype=np.int64)
    n_keys = 0
    j = 0
    r = 0
    for s in range(n):
        if not plain[s]:
            j += counts[s]
            continue
        for _ in range(counts[s]):
            fid = ids[j]
            col = fact_cols[fid]
            if col >= 0:
                if present[r, col]:
                    weights[r, col] = 1.0 - (1.0 - weights[r, col]) * (1.0 - fact_probs[fid])
                else:
                    weights[r, col] = fact_probs[fid]
                    present[r, col] = True
            elif col == -1:
                key_ids[n_keys] = fid
                n_keys += 1
                per_row[r] += 1
            j += 1
        r += 1
    per = per_row[0] if n_rows else 0
    for r in range(n_rows):
        if per_row[r] != per:
            per = -1
            break
    return plain, weights, present, key_ids[:n_keys], per_row, per


@numba.njit(cache=True, nogil=True)
def _entries(plan_of, plan_slots, plan_offsets, plan_parts, known):  # pragma: no cover
    """The interpreter's entries of a batch: per row ``r`` with a plan (``plan_of[r] >= 0``)
    and circuit ``k`` of its plan, the circuit's slot, the row and the output offset; the
    plans used whose circuit is the key's own (not parts), in plan order (the circuit cache
    marks them recently used); and two counters: the circuits of the plans used that were
    made before this batch (``< known``), and the rows whose plan is made of parts."""
    n = 0
    for r in range(plan_of.shape[0]):
        if plan_of[r] >= 0:
            for k in range(plan_slots.shape[1]):
                if plan_slots[plan_of[r], k] >= 0:
                    n += 1
    e_slot = np.empty(n, dtype=np.int64)
    e_row = np.empty(n, dtype=np.int64)
    e_offset = np.empty(n, dtype=np.int64)
    used = np.zeros(plan_slots.shape[0], dtype=np.bool_)
    part_rows = 0
    e = 0
    for r in range(plan_of.shape[0]):
        plan = plan_of[r]
        if plan >= 0:
            used[plan] = True
            part_rows += plan_parts[plan]
            for k in range(plan_slots.shape[1]):
                if plan_slots[plan, k] >= 0:
                    e_slot[e] = plan_slots[plan, k]
                    e_row[e] = r
                    e_offset[e] = plan_offsets[plan, k]
                    e += 1
    hits = 0
    whole = np.empty(used.shape[0], dtype=np.int64)
    w = 0
    for plan in range(used.shape[0]):
        if used[plan]:
            if plan < known:
                for k in range(plan_slots.shape[1]):
                    hits += plan_slots[plan, k] >= 0
            if not plan_parts[plan]:
                whole[w] = plan
                w += 1
    return e_slot, e_row, e_offset, whole[:w], hits, part_rows


class Library:
    """Circuits in use, concatenated, so that one call of the interpreter evaluates a whole
    batch, whatever circuits (one per key, per label group) its states need. Circuits of one
    structure (the same rules for each of the agent's cells) share their nodes; each adds only
    its row of leaf constants and weight columns (its *slot*)."""

    def __init__(self, tables: bool = True) -> None:
        self._with_tables = tables  # register circuits' tabulated forms (:func:`tabulate`)
        self._templates: dict[bytes, int] = {}
        self._template_circuits: list[Circuit] = []
        self._slots: list[tuple[int, Circuit]] = []  # slot -> (template, circuit)
        self._columns: dict[tuple[int, ...], int] = {}  # output columns -> offset in _cols
        self._cols: list[int] = []
        self._arrays: tuple | None = None
        # a circuit's tabulated form (:func:`tabulate`) is a slot of its own, taken by the
        # states whose weights on its columns are 0 or 1
        self._tabulated: dict[int, int] = {}  # slot -> its tabulated form's slot

    def __len__(self) -> int:
        return len(self._slots) - len(self._tabulated)

    def _add(self, circuit: "Circuit | Tabulated") -> int:
        template = self._templates.get(circuit.structure)
        if template is None:
            template = self._templates[circuit.structure] = len(self._template_circuits)
            self._template_circuits.append(circuit)
        self._slots.append((template, circuit))
        self._arrays = None
        return len(self._slots) - 1

    def slot(self, circuit: Circuit) -> int:
        """Register ``circuit`` (and its tabulated form, where it has one); its slot."""
        index = self._add(circuit)
        tabulated = circuit.tabulated if self._with_tables else None
        if tabulated is not None:
            self._tabulated[index] = self._add(tabulated)
        return index

    def columns(self, cols: tuple[int, ...]) -> int:
        """The offset of an output-column list (where a circuit's outputs go in a row)."""
        offset = self._columns.get(cols)
        if offset is None:
            offset = self._columns[cols] = len(self._cols)
            self._cols.extend(cols)
            self._arrays = None
        return offset

    def _build(self) -> tuple:
        i64 = lambda x: np.array(x, dtype=np.int64)  # noqa: E731
        templates = self._template_circuits
        node_off, idx_off, out_off = [0], [0], [0]
        for c in templates:
            node_off.append(node_off[-1] + len(c.schedule.op))
            idx_off.append(idx_off[-1] + len(c.schedule.operands))
            out_off.append(out_off[-1] + len(c.outputs))
        cat = lambda parts, dtype: (np.concatenate(parts).astype(dtype) if parts  # noqa: E731
                                    else np.zeros(0, dtype))
        node_lo = cat([c.schedule.lo + off for c, off in zip(templates, idx_off)], np.int64)
        node_hi = cat([c.schedule.hi + off for c, off in zip(templates, idx_off)], np.int64)
        tables = [getattr(c, "tables", np.zeros(0)) for _, c in self._slots]  # (tabulated)
        slot_off = {k: [0] for k in ("const", "pos", "neg", "tables")}
        for (_, c), t in zip(self._slots, tables):
            for k, a in (("const", c.const_val), ("pos", c.pos_col), ("neg", c.neg_col),
                         ("tables", t)):
                slot_off[k].append(slot_off[k][-1] + len(a))
        max_rows = max([c.schedule.n_rows for c in templates], default=1)
        operands = cat([c.schedule.operands for c in templates], np.int64)
        operands[operands < 0] = max_rows  # the interpreter's row of ones
        aux = cat([getattr(c, "aux", np.zeros(len(c.schedule.op), dtype=np.int64))
                   for c in templates], np.int64)
        # per slot: its tabulated form's slot (-1: none) and the columns that must be 0 or 1
        alt = [self._tabulated.get(index, -1) for index in range(len(self._slots))]
        alt_cols = [self._slots[a][1].columns if a >= 0 else np.zeros(0, np.int64) for a in alt]
        alt_n = i64([len(c) for c in alt_cols])
        alt_hi = np.cumsum(alt_n)
        alt_lo = alt_hi - alt_n
        return (i64(node_off), cat([c.schedule.op for c in templates], np.int64), node_lo,
                node_hi, cat([c.schedule.dst for c in templates], np.int64), aux, operands,
                i64(out_off),
                cat([c.schedule.outputs for c in templates], np.int64),
                i64([len(c.const_val) for c in templates]),
                i64([len(c.pos_col) for c in templates]),
                i64([len(c.neg_col) for c in templates]), i64([t for t, _ in self._slots]),
                i64(slot_off["const"][:-1]), i64(slot_off["pos"][:-1]), i64(slot_off["neg"][:-1]),
                cat([c.const_val for _, c in self._slots], np.float64),
                cat([c.pos_col for _, c in self._slots], np.int64),
                cat([c.neg_col for _, c in self._slots], np.int64),
                i64(slot_off["tables"][:-1]), cat(tables, np.float64), max_rows,
                np.array(self._cols, dtype=np.int64), i64(alt), alt_lo, alt_hi,
                cat(alt_cols, np.int64))

    def evaluate(self, weights: np.ndarray, slots, rows, out_rows, col_offsets, out: np.ndarray
                 ) -> None:
        """Entry ``e``: the circuit in ``slots[e]`` on ``weights[rows[e]]``, its outputs into
        ``out[out_rows[e]]`` at the columns from ``col_offsets[e]`` (None: 0, 1, ...)."""
        if col_offsets is None:
            col_offsets = [self.columns(tuple(range(out.shape[1])))] * len(slots)
        if self._arrays is None:
            self._arrays = self._build()
        i64 = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
        _interpret(*self._arrays, np.ascontiguousarray(weights, dtype=np.float64), i64(slots),
                   i64(rows), i64(out_rows), i64(col_offsets), out)


#: states evaluated side by side: node values are a [rows, _LANES] block, so each node's
#: operation runs over the states of a group in one vectorised loop (64: the fastest of 8 to
#: 128 on movers_jam.pl's 5,912-row circuit, docs/performance.md)
_LANES = 64


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _interpret(t_node_off, node_op, node_lo, node_hi, node_dst, node_aux, idx, t_out_off,
               outputs, t_const, t_pos, t_neg, s_template, s_const, s_pos, s_neg, const, pos,
               neg, s_table, tables, max_rows, cols, s_alt, alt_lo, alt_hi, alt_cols, weights,
               slots, e_row, e_out_row, e_cols,
               out):  # pragma: no cover (compiled; its Python is never run)
    """The circuit interpreter. An entry whose slot has a tabulated form (``s_alt``) takes
    it where its weights on the form's columns (``alt_cols[alt_lo[g]:alt_hi[g]]``) are all 0
    or 1. Entries (grouped by circuit structure, in a stable order) are taken
    up to ``_LANES`` of one structure at a time; node by node in the schedule's order (each
    structure's :func:`_fuse` schedule, topological: node ``u`` writes row ``node_dst[u]``,
    none of its operands), each node computed for all of them. Each state's n-ary sums and
    products accumulate left to right, as one state alone would (IEEE division: 0/0 is nan;
    no fused multiply-add), so an answer does not depend on the batch. Rows
    ``0 .. max_rows - 1`` hold node values, row ``max_rows`` ones (what a plain term of a sum
    of products is multiplied by)."""
    v = np.empty((max_rows + 1, _LANES))
    v[max_rows, :] = 1.0
    tb = np.zeros(_LANES, dtype=np.int64)  # per state of a group: its slot's tables
    e_slot = slots.copy()
    for e in range(e_slot.shape[0]):
        g = e_slot[e]
        if s_alt[g] >= 0:
            binary = True
            for q in range(alt_lo[g], alt_hi[g]):
                w = weights[e_row[e], alt_cols[q]]
                if w != 0.0 and w != 1.0:
                    binary = False
                    break
            if binary:
                e_slot[e] = s_alt[g]
    order = np.argsort(s_template[e_slot], kind="mergesort")
    n_entries = order.shape[0]
    i = 0
    while i < n_entries:
        t = s_template[e_slot[order[i]]]
        j = i + 1
        while j < n_entries and j - i < _LANES and s_template[e_slot[order[j]]] == t:
            j += 1
        m = j - i
        nc, npos, nneg = t_const[t], t_pos[t], t_neg[t]
        for b in range(m):
            e = order[i + b]
            g, r = e_slot[e], e_row[e]
            c0, p0, n0 = s_const[g], s_pos[g], s_neg[g]
            tb[b] = s_table[g]
            for a in range(nc):
                v[a, b] = const[c0 + a]
            for a in range(npos):
                v[nc + a, b] = weights[r, pos[p0 + a]]
            for a in range(nneg):
                v[nc + npos + a, b] = 1.0 - weights[r, neg[n0 + a]]
        for u in range(t_node_off[t], t_node_off[t + 1]):
            lo, hi, op = node_lo[u], node_hi[u], node_op[u]
            d = node_dst[u]
            s = idx[lo]
            if op == 4:  # _SOP: operand pairs (a, b) add a * b; a plain term (a, ones) adds
                # a * 1.0, which is a exactly, so the loop has no branch. The terms are added
                # left to right into the node's own row (no operand's), up to three a pass:
                # each pass reads and writes that row once
                n = (hi - lo) // 2
                s2 = idx[lo + 1]
                if n >= 3:
                    s3, s4, s5, s6 = idx[lo + 2], idx[lo + 3], idx[lo + 4], idx[lo + 5]
                    for b in range(m):
                        v[d, b] = ((v[s, b] * v[s2, b] + v[s3, b] * v[s4, b])
                                   + v[s5, b] * v[s6, b])
                    q = lo + 6
                elif n == 2:
                    s3, s4 = idx[lo + 2], idx[lo + 3]
                    for b in range(m):
                        v[d, b] = v[s, b] * v[s2, b] + v[s3, b] * v[s4, b]
                    q = lo + 4
                else:
                    for b in range(m):
                        v[d, b] = v[s, b] * v[s2, b]
                    q = lo + 2
                while q + 6 <= hi:
                    s, s2, s3, s4, s5, s6 = (idx[q], idx[q + 1], idx[q + 2], idx[q + 3],
                                             idx[q + 4], idx[q + 5])
                    for b in range(m):
                        v[d, b] = (((v[d, b] + v[s, b] * v[s2, b]) + v[s3, b] * v[s4, b])
                                   + v[s5, b] * v[s6, b])
                    q += 6
                if q + 4 <= hi:
                    s, s2, s3, s4 = idx[q], idx[q + 1], idx[q + 2], idx[q + 3]
                    for b in range(m):
                        v[d, b] = (v[d, b] + v[s, b] * v[s2, b]) + v[s3, b] * v[s4, b]
                    q += 4
                if q < hi:
                    s, s2 = idx[q], idx[q + 1]
                    for b in range(m):
                        v[d, b] = v[d, b] + v[s, b] * v[s2, b]
            elif hi - lo == 2 and op < 2:  # a binary sum or product (most nodes): one pass
                s2 = idx[lo + 1]
                if op == 1:
                    for b in range(m):
                        v[d, b] = v[s, b] * v[s2, b]
                else:
                    for b in range(m):
                        v[d, b] = v[s, b] + v[s2, b]
            elif op == 2:  # _DIV
                s2 = idx[lo + 1]
                for b in range(m):
                    v[d, b] = v[s, b] / v[s2, b]
            elif op == 3:  # _COMP
                for b in range(m):
                    v[d, b] = 1.0 - v[s, b]
            elif op == 5:  # _TABLE: the value its index picks from the state's slot's table
                a0 = node_aux[u]
                for b in range(m):
                    v[d, b] = tables[tb[b] + a0 + np.int64(v[s, b])]
            elif op == 6:  # _CODE: bit i (a 0 or 1 leaf) times 2^i, summed (exact)
                for b in range(m):
                    v[d, b] = v[s, b]
                for q in range(lo + 1, hi):
                    s, f = idx[q], float(1 << (q - lo))
                    for b in range(m):
                        v[d, b] = v[d, b] + v[s, b] * f
            else:  # an n-ary sum or product, left to right in the node's row
                for b in range(m):
                    v[d, b] = v[s, b]
                if op == 0:  # _ADD
                    for q in range(lo + 1, hi):
                        s = idx[q]
                        for b in range(m):
                            v[d, b] = v[d, b] + v[s, b]
                else:  # _MUL
                    for q in range(lo + 1, hi):
                        s = idx[q]
                        for b in range(m):
                            v[d, b] = v[d, b] * v[s, b]
        o0 = t_out_off[t]
        for b in range(m):
            e = order[i + b]
            c = e_cols[e]
            for o in range(t_out_off[t + 1] - o0):
                out[e_out_row[e], cols[c + o]] = v[outputs[o0 + o], b]
        i = j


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
                    limits: Limits | None = None, labels: Sequence[str] | None = None,
                    coins: bool = False) -> Circuit:
    """Ground + compile the pack with ``atoms`` as re-weightable input facts and ``fixed``
    (atom, probability) facts baked in (ProbLog then simplifies them away); trace the circuit.
    ``labels``: the outputs (default: all of the pack's). ``coins``: annotated disjunctions
    as independent coins (:mod:`dio_bench.oracle.rewrite`) and the SDD's vtree ordered by
    input atom and minimised while compiling: what a pack past the limits as written is
    retried with.

    ProbLog runs in a bounded worker process: past ``limits`` (default :meth:`Limits.resolve`)
    this raises :class:`~dio_bench.oracle.bounded.LimitExceeded`; a ProbLog error is a
    :class:`~dio_bench.errors.RulePackError`.
    """
    request = {"op": "compile", "program": pack.program_text,
               "labels": list(pack.labels if labels is None else labels),
               "atoms": list(atoms), "fixed": [[a, float(p)] for a, p in fixed],
               "trusted": pack.trusted, "coins": coins}
    try:
        reply, arrays = bounded.run(request, limits or Limits.resolve())
    except WorkerError as err:
        raise RulePackError(f"compilation failed: {err}", *pack.where(err.line)) from None
    return Circuit(params={atom: k for k, atom in enumerate(atoms)},
                   n_nodes=int(reply["n_nodes"]), **{k: arrays[k] for k in Circuit.ARRAYS})


def trace_circuit(program_text: str, labels: Sequence[str], atoms: Sequence[str],
                  fixed: Sequence[tuple[str, float]], engine, coins: bool = False) -> Circuit:
    """:func:`compile_circuit`'s work, in this process (the worker runs it): unbounded."""
    params = {atom: k for k, atom in enumerate(atoms)}
    inputs = ("".join(f"dio_w({k})::{atom}.\n" for atom, k in params.items())
              + "".join(f"{atom}.\n" if p == 1.0 else f"{p!r}::{atom}.\n" for atom, p in fixed)
              + "".join(f"query({label}).\n" for label in labels))
    tracer = _Tracer()
    if coins:
        program = coins_program(program_text)
        for clause in PrologString(inputs):
            program.add_clause(clause)
        dag = LogicDAG.create_from(LogicFormula.create_from(program, engine=engine))
        sdd = build_dd(dag, _OrderedSDD(input_anchored_order(dag, atoms)))
    else:
        sdd = get_evaluatable("sdd").create_from(PrologString(program_text + "\n" + inputs),
                                                 engine=engine)
    result = sdd.evaluate(semiring=tracer)
    by_name = {str(term): value for term, value in result.items()}
    outputs = [tracer.node(by_name.get(label, ("k", 0.0))) for label in labels]
    return _flatten(tracer, params, outputs)


def input_anchored_order(dag: LogicDAG, inputs: Sequence[str]) -> list[int]:
    """The SDD variables of ``dag``'s atoms (the k-th atom is variable k, as ProbLog numbers
    them) in the order a vtree's leaves take them: each input atom at its place in ``inputs``,
    followed by the atoms first conjoined with it (its annotated disjunction's coins, its
    probabilistic facts), then every atom conjoined with no input, in ground order.

    ProbLog's own order is the ground order: every input first, then every coin, so an input's
    coins sit far from it in the vtree. Anchored, the leaves of one mover stay together and
    spatially close inputs stay close (the universe's order), and a label over pairs of movers
    compiles faster into a smaller circuit (docs/performance.md). The order only shapes the
    circuit: it computes the same distribution."""
    where = {a: k for k, a in enumerate(inputs)}
    place = {i: where.get(str(n.name)) for i, n, t in dag if t == "atom"}  # (ground order)
    anchor = {i: p for i, p in place.items() if p is not None}
    for _i, node, t in dag:
        kids = [abs(c) for c in node.children] if t == "conj" else ()
        found = [place[c] for c in kids if place.get(c) is not None]
        for c in kids if found else ():
            if c in place:
                anchor.setdefault(c, min(found))
    ranked = sorted(enumerate(place), key=lambda ki: (anchor.get(ki[1], len(inputs)),
                                                      place[ki[1]] is None, ki[0]))
    return [k + 1 for k, _i in ranked]


class _OrderedSDD(SDD):
    """ProbLog's SDD on a balanced vtree with its leaves in ``order`` (SDD variables), and the
    vtree minimised while compiling (ProbLog's own: a balanced vtree in ground order)."""

    def __init__(self, order: list[int]) -> None:
        super().__init__(sdd_auto_gc=True)
        self._order = order

    def _create_manager(self) -> SDDManager:
        manager = SDDManager(varcount=len(self._order), auto_gc=True)
        if len(self._order) < 2 or not hasattr(manager, "_SDDManager__manager"):
            return manager  # (no order to give, or another ProbLog: its own order then)
        vtree = Vtree(var_count=len(self._order), var_order=self._order, vtree_type="balanced")
        # ProbLog's manager takes a vtree only X-constrained; its PySDD manager is private
        # (name-mangled), so the ordered one is put in its place before any atom is added.
        # (PySDD's constructor given a vtree leaves minimisation off: it is turned on here)
        ordered = SddManager.from_vtree(vtree)
        ordered.auto_gc_and_minimize_on()
        manager._SDDManager__manager = ordered
        return manager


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


def _noisy_or(entries) -> dict:
    """``(atom, p)`` pairs -> ``{atom: p}``, an atom given twice as two independent facts."""
    combined: dict = {}
    for atom, p in entries:
        combined[atom] = 1.0 - (1.0 - combined[atom]) * (1.0 - p) if atom in combined else p
    return combined


class CompileLimitWarning(RuntimeWarning):
    """A circuit exceeded the compile limits; the engine answers from smaller circuits."""


class CompiledEngine:
    """Same answers as :class:`ReferenceEngine`, at microseconds per state.

    Three layers, each exact: an LRU memo of answers per fact list (an RL agent revisits the
    same local situations constantly), circuits per *key* (the facts outside the declared
    universe) in an LRU cache backed by an on-disk cache, and one interpreter call per batch
    over every circuit its states need (:class:`Library`).

    Every compilation is bounded (``limits``: time and memory, see
    :mod:`dio_bench.oracle.bounded`). When the circuit over a key's whole universe exceeds a
    limit, the states of that key are answered, still exactly, from one circuit per label
    group with the annotated disjunctions as coins (:meth:`_parts`); past the limit again,
    from circuits over only the universe atoms each state has (few, usually), and when such
    a circuit exceeds the limit too, by the reference engine (bounded as well). Once one
    circuit of a kind was past the limits, that kind is not attempted for further keys (those
    states take the next exact path), so an engine spends the limit once per kind, not once
    per key. This is warned about once, counted in :meth:`stats` (``limit_exceeded``,
    ``limit_skipped``, ``part_states``, ``seen_compilations``, ``deferred``, ``fallbacks``)
    and remembered in the disk cache, so the next trial does not spend the limit again.
    """

    name = "compiled"

    def __init__(self, pack: RulePack, max_circuits: int = 512, max_memo: int = 65_536,
                 max_parsed: int = 262_144, disk_cache: "DiskCache | None | bool" = True,
                 limits: Limits | None = None, tables: bool = True):
        self.pack = pack
        self.tables = tables  # look a large circuit's small parts up (:func:`tabulate`)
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
        self._parts_exceeded = False
        self._groups: list[tuple[tuple[int, ...], frozenset[tuple[str, int]]]] | None = None
        self._signatures: dict[str, tuple[str, int]] = {}
        self._part_lists: dict[frozenset, list[tuple[tuple[int, ...], Circuit]]] = {}
        self._warned = False
        self._memo: OrderedDict[tuple[str, ...], np.ndarray] = OrderedDict()
        self._library = Library(tables)  # the circuits in use, for the interpreter
        self._sightings: OrderedDict[object, int] = OrderedDict()  # deferred circuits' uses
        self._generation = 0
        self.max_slots = 4 * max_circuits + 64  # the library's slots, before it is renewed
        #: key -> its plan (in this library): the circuits its states are answered from; a
        #: key met again skips the circuit and part lookups. Plan ``k``'s row of the plan
        #: table: its circuits' slots (-1 past them) and output offsets, and whether they are
        #: per label group
        self._plans: dict[frozenset, int] = {}
        self._plans_generation = 0  # the library's generation they name slots of
        self._plan_keys: list[frozenset] = []
        self._plan_slots = np.full((0, max(len(pack.labels), 1)), -1, dtype=np.int64)
        self._plan_offsets = np.zeros_like(self._plan_slots)
        self._plan_parts = np.zeros(0, dtype=bool)
        #: the facts met (:meth:`_parse`), by id: column, probability, and a key atom's item;
        #: a key's fact ids -> the key
        self._fact_ids: dict[str, int] = {}
        self._fact_cols = np.zeros(0, dtype=np.int64)
        self._fact_probs = np.zeros(0)
        self._fact_items: list[tuple[str, float] | None] = []
        self._keys: dict[tuple[int, ...], frozenset] = {}
        self._disk = DiskCache.default() if disk_cache is True else (disk_cache or None)
        self._stats = {"states": 0, "batches": 0, "memo_hits": 0, "circuit_hits": 0,
                       "disk_hits": 0, "compilations": 0, "fallbacks": 0, "evictions": 0,
                       "limit_exceeded": 0, "limit_skipped": 0, "seen_compilations": 0,
                       "deferred": 0, "part_states": 0,
                       "compile_s": 0.0, "eval_s": 0.0}

    def stats(self) -> dict[str, float]:
        """Counters: states served, memo and circuit hits, compilations, fallbacks, time."""
        return {**self._stats, "cached_circuits": len(self._circuits), "memo_size": len(self._memo)}

    def _parse(self, fact: str) -> int:
        """``fact``'s id. Its column: its atom's weight column if the atom is in the universe,
        -1 for a key atom (its item: ``(atom, probability)``), -2 for an irrelevant one (its
        predicate occurs nowhere in the pack), -3 if it is not a plain ground fact."""
        parsed = parse_fact(fact)
        col, prob, item = -3, 0.0, None
        if parsed is not None:
            atom, prob, sig = parsed
            mentioned = self.pack.mentioned
            col = -2 if mentioned is not None and sig not in mentioned else self._columns.get(
                atom, -1)
            item = (atom, prob) if col == -1 else None
        fid = self._fact_ids[fact] = len(self._fact_items)
        if fid == len(self._fact_cols):  # (room doubled: appending stays cheap)
            self._fact_cols = np.concatenate([self._fact_cols, np.zeros(max(fid, 1024), np.int64)])
            self._fact_probs = np.concatenate([self._fact_probs, np.zeros(max(fid, 1024))])
        self._fact_cols[fid], self._fact_probs[fid] = col, prob
        self._fact_items.append(item)
        return fid

    def _key(self, ids: tuple[int, ...]) -> frozenset:
        """The key of a state whose facts outside the universe have these ids (an atom given
        twice: two independent facts)."""
        key = [self._fact_items[fid] for fid in ids]
        if len(key) > 1 and len(dict(key)) < len(key):
            key = list(_noisy_or(key).items())
        key = self._keys[ids] = frozenset(key)
        return key

    def _circuit(self, key: object, atoms: Sequence[str] | None = None,
                 fixed: Sequence[tuple[str, float]] | None = None,
                 uses: int = 0, part: tuple[int, ...] | None = None) -> "Circuit | object | None":
        """The circuit for ``key`` (from memory, disk, or compiled); None past the limits.
        ``atoms`` are its weights (default: the universe), ``fixed`` the facts baked in
        (default: the key's).

        ``uses``: the states that want a circuit of only their own facts (no declared
        universe, or past its limits). Compiling one costs about what the reference engine
        takes for a state, and it pays only if it serves a second state (the answer memo
        already serves a repeated one), so the first sighting of such a circuit is
        :data:`DEFERRED` (its states go to the reference engine) and the second compiles it:
        no path is slower than the reference engine on states it has not met.

        ``part``: the label columns of a circuit for only those labels, compiled with the
        annotated disjunctions as coins (:meth:`_parts`)."""
        circuit = self._circuits.get(key)
        if circuit is not None:
            self._circuits.move_to_end(key)
            self._stats["circuit_hits"] += 1
            return circuit
        if key in self._over_limit:
            return None
        if atoms is None:
            atoms, fixed = self._universe, sorted(key)
        labels = None if part is None else [list(self.pack.labels)[c] for c in part]
        # (the variant names how the circuit is compiled: a circuit or a limit marker on
        # disk from another compilation is not this one's)
        variant = "" if part is None else "coins, vtree by inputs, labels " + ",".join(labels)
        circuit = self._disk.load(self.pack, atoms, fixed, variant) if self._disk else None
        if circuit is None and uses:
            seen = self._sightings.pop(key, 0) + uses
            if seen < 2:
                if len(self._sightings) >= 65_536:
                    self._sightings.popitem(last=False)
                self._sightings[key] = seen
                return DEFERRED
        if circuit is None and (self._parts_exceeded if part is not None else
                                self._universe_exceeded and atoms is self._universe):
            # one circuit of this kind was past the limits: the others (other keys) most
            # likely are too; not spending the limit again for each is what bounds the
            # engine's total compile time
            self._stats["limit_skipped"] += 1
            self._over_limit[key] = "another circuit of the universe exceeded the limits"
            return None
        if circuit is not None:
            self._stats["disk_hits"] += 1
        else:
            # a circuit over the whole universe past the limits for one key marks its kind for
            # every key, on disk too: a parallel or later trial skips the others at once
            markers = [(fixed, variant)] + ([((), variant + "|any key")]
                                            if self._universe and atoms is self._universe else [])
            for marked, tag in markers if self._disk else ():
                cause = self._disk.limit_hit(self.pack, atoms, marked, self.limits, tag)
                if cause is not None:
                    return self._exceeded(key, atoms, f"{cause} (in an earlier run)", part)
            t0 = time.perf_counter()
            try:
                circuit = compile_circuit(self.pack, atoms, fixed, self.limits, labels,
                                          coins=part is not None)
            except LimitExceeded as err:
                self._stats["compile_s"] += time.perf_counter() - t0
                for marked, tag in markers if self._disk else ():
                    self._disk.mark_limit(self.pack, atoms, marked, err.cause, self.limits, tag)
                return self._exceeded(key, atoms, str(err), part)
            self._stats["compile_s"] += time.perf_counter() - t0
            self._stats["compilations"] += 1
            if self._disk:
                self._disk.save(self.pack, atoms, fixed, circuit, variant)
        self._circuits[key] = circuit
        if len(self._circuits) > self.max_circuits:
            self._circuits.popitem(last=False)
            self._stats["evictions"] += 1
        return circuit

    def _exceeded(self, key: object, atoms: Sequence[str], cause: str,
                  part: tuple[int, ...] | None = None) -> None:
        if len(self._over_limit) >= 65_536:
            self._over_limit.clear()
        self._over_limit[key] = cause
        if part is not None:
            self._parts_exceeded = True
        elif atoms is self._universe:
            self._universe_exceeded = True
        self._stats["limit_exceeded"] += 1
        if not self._warned and self._universe:  # (without a universe: an error follows)
            self._warned = True
            warnings.warn(f"{self.pack.source}: the circuit over {len(atoms)} input atoms exceeded "
                          f"the compile limits: {cause}; its states are answered exactly from "
                          f"circuits per group of labels (annotated disjunctions as coins), "
                          f"else over the atoms each state has (see oracle.stats())",
                          CompileLimitWarning, stacklevel=2)
        return None

    def _label_groups(self) -> list[tuple[tuple[int, ...], frozenset[tuple[str, int]]]]:
        """The labels split by the key predicates their rules reach: (label columns, key
        signatures). A label that reaches none needs one circuit for every key."""
        if self._groups is None:
            depends, keys = self.pack.depends, self.pack.keys
            by_keys: dict[frozenset, list[int]] = {}
            for c, label in enumerate(self.pack.labels):
                reach = (keys if depends is None
                         else frozenset(k for k in keys if k in depends[label]))
                by_keys.setdefault(reach, []).append(c)
            self._groups = [(tuple(cols), reach) for reach, cols in by_keys.items()]
        return self._groups

    def _parts(self, key: frozenset) -> list[tuple[tuple[int, ...], Circuit]] | None:
        """Past the limits with the pack as written: one circuit per label group, each over
        the universe with only the key facts its labels reach, annotated disjunctions as
        coins and the vtree ordered by input atom and minimised. None if one of them is past
        the limits too."""
        parts = self._part_lists.get(key)
        if parts is not None:
            self._stats["circuit_hits"] += len(parts)
            return parts
        if self._parts_exceeded:  # one part was past the limits: none is compiled any more
            return None
        parts = []
        # the groups that reach no key first: one circuit for every key, so a failure shows
        # before any per-key circuit is compiled in vain
        for cols, reach in sorted(self._label_groups(), key=lambda group: len(group[1])):
            sub = frozenset(item for item in key if self._signature(item[0]) in reach)
            circuit = self._circuit(("part", cols, sub), self._universe, sorted(sub), part=cols)
            if circuit is None:
                return None
            parts.append((cols, circuit))
        if len(self._part_lists) >= self.max_circuits:  # (bounded like the circuit cache)
            self._part_lists.clear()
        self._part_lists[key] = parts
        return parts

    def _signature(self, atom: str) -> tuple[str, int]:
        sig = self._signatures.get(atom)
        if sig is None:
            term = Term.from_string(atom)
            if len(self._signatures) >= 65_536:
                self._signatures.clear()
            sig = self._signatures[atom] = (str(term.functor), term.arity)
        return sig

    def query_batch(self, batch: Sequence[Sequence[str]]) -> np.ndarray:
        """``[batch, labels]`` probabilities, columns in label declaration order."""
        out = np.empty((len(batch), len(self.pack.labels)))
        self._renew_tables()
        stats = self._stats
        if self.max_memo > 0:
            todo, memo_keys = self._memo_misses(batch, out)
            states = [batch[i] for i in todo]
        else:  # (no call per state when the memo is off: the fact lists are the keys)
            todo, memo_keys, states = range(len(batch)), batch, batch
        plain, row_keys, weights, atoms = self._read(states)
        rows = todo  # a weights row's batch index
        if len(row_keys) < len(states):
            for s in np.flatnonzero(~plain).tolist():  # not plain ground facts
                i = todo[s]
                out[i] = self._reference.query(states[s])
                stats["fallbacks"] += 1
                self._remember(memo_keys[i], out[i])
            rows = [todo[s] for s in np.flatnonzero(plain).tolist()]
        known = len(self._plan_keys)  # the plans made before this batch
        plan_of = list(map(self._plans.get, row_keys))
        jobs, job_members = [], []
        if None in plan_of:  # keys with no plan in this library: their circuits
            new: dict[frozenset, list[int]] = {}
            for r, plan in enumerate(plan_of):
                if plan is None:
                    new.setdefault(row_keys[r], []).append(r)
            for key, members in new.items():
                plan = self._plan(key, members, rows, memo_keys, out, atoms, jobs, job_members)
                for r in members:
                    plan_of[r] = plan
        # every other state, through the interpreter: an entry per state and circuit of its
        # plan (slot, output offset)
        plan_of = np.array(plan_of, dtype=np.int64)
        e_slot, e_row, e_offset, whole, hits, part_rows = _entries(
            plan_of, self._plan_slots, self._plan_offsets, self._plan_parts, known)
        stats["circuit_hits"] += hits
        stats["part_states"] += part_rows
        circuits = self._circuits
        for plan in whole.tolist():  # recently used, as a lookup marks it
            if self._plan_keys[plan] in circuits:
                circuits.move_to_end(self._plan_keys[plan])
        t0 = time.perf_counter()
        if e_row.size:
            # (rows is a range only where it is the whole batch, without the memo: the
            # identity)
            out_rows = e_row if isinstance(rows, range) else np.array(rows, dtype=np.int64)[e_row]
            self._library.evaluate(weights, e_slot, e_row, out_rows, e_offset, out)
            if self.max_memo > 0:
                for r in np.flatnonzero(plan_of >= 0).tolist():
                    self._remember(memo_keys[rows[r]], out[rows[r]])
        for members, values in zip(job_members, evaluate_many(jobs)):
            for r, (i, memo_key, _) in enumerate(members):
                out[i] = values[r]
                self._remember(memo_key, values[r])
        stats["eval_s"] += time.perf_counter() - t0
        stats["states"] += len(batch)
        stats["batches"] += 1
        return out

    def _renew_tables(self) -> None:
        """The bounded tables, renewed when full, between batches (a batch's rows name their
        entries): the library (evicted circuits' slots) and with it the plans; the plans
        (bounded like the circuit cache); the facts read, and with them the keys (which name
        facts by id); the keys (a few facts can make many)."""
        if len(self._library) > self.max_slots:
            self._library = Library(self.tables)
            self._generation += 1
        if self._generation != self._plans_generation or len(self._plans) >= self.max_circuits:
            self._plans.clear()
            self._plan_keys.clear()
            self._plans_generation = self._generation
        if len(self._fact_items) >= self.max_parsed:
            self._fact_ids.clear()
            self._fact_items.clear()
            self._keys.clear()
        if len(self._keys) >= self.max_parsed:
            self._keys.clear()

    def _plan(self, key: frozenset, members: list[int], rows: list[int], memo_keys, out,
              atoms, jobs: list, job_members: list) -> int:
        """The plan of a key met for the first time in this library (its circuits, compiled
        or found), or -1 if its states (weights rows ``members``) are answered otherwise: by
        the reference engine (into ``out``), or by circuits of their own atoms (into
        ``jobs``)."""
        circuit = self._circuit(key, uses=0 if self._universe else len(members))
        if circuit is DEFERRED:  # no universe: the key is every fact, one answer
            answer = self._reference.query(memo_keys[rows[members[0]]])
            for r in members:
                out[rows[r]] = answer
                self._remember(memo_keys[rows[r]], answer)
            self._stats["fallbacks"] += len(members)
            self._stats["deferred"] += len(members)
            return -1
        parts = [(None, circuit)] if circuit is not None else (
            self._parts(key) if self._universe else None)
        if parts is None:  # past the limits: smaller circuits, then the reference
            seen = [(rows[r], memo_keys[rows[r]], atoms(r)) for r in members]
            self._seen_jobs(key, seen, out, jobs, job_members)
            return -1
        plan = self._plans[key] = len(self._plan_keys)
        self._plan_keys.append(key)
        if plan == len(self._plan_parts):  # (room doubled)
            room = max(plan, 64)
            self._plan_slots = np.concatenate([self._plan_slots, np.full(
                (room, self._plan_slots.shape[1]), -1, dtype=np.int64)])
            self._plan_offsets = np.concatenate([self._plan_offsets, np.zeros(
                (room, self._plan_offsets.shape[1]), dtype=np.int64)])
            self._plan_parts = np.concatenate([self._plan_parts, np.zeros(room, dtype=bool)])
        all_labels = tuple(range(len(self.pack.labels)))
        self._plan_slots[plan] = -1
        for k, (label_cols, part) in enumerate(parts):
            self._plan_slots[plan, k] = self._slot(part)
            self._plan_offsets[plan, k] = self._library.columns(
                all_labels if label_cols is None else label_cols)
        self._plan_parts[plan] = circuit is None
        return plan

    def _memo_misses(self, batch: Sequence[Sequence[str]], out: np.ndarray
                     ) -> tuple[list[int], list[tuple[str, ...]]]:
        """Answers the states the memo holds; the indices of the others, and every state's
        memo key."""
        memo, todo = self._memo, []
        memo_keys = [tuple(facts) for facts in batch]
        for i, memo_key in enumerate(memo_keys):
            hit = memo.get(memo_key)
            if hit is None:
                todo.append(i)
            else:
                memo.move_to_end(memo_key)
                out[i] = hit
        self._stats["memo_hits"] += len(batch) - len(todo)
        return todo, memo_keys

    def _read(self, states: Sequence[Sequence[str]]):
        """The states' facts, read together (a dictionary lookup per fact, the rest compiled):
        ``(plain, keys, weights, atoms)``.

        ``plain[s]``: state ``s`` is plain ground facts (the others go to the reference
        engine); the plain ones are the rows of ``weights``, in order: ``[rows, universe]``
        probabilities, an absent atom 0. ``keys``: each row's key (its facts outside the
        universe, baked into its circuit). ``atoms(r)``: row ``r``'s universe atoms,
        ``{column: weight}``."""
        n = len(states)
        counts = np.fromiter(map(len, states), np.int64, n)
        get = self._fact_ids.get
        ids = np.fromiter(map(get, chain.from_iterable(states), repeat(-1)), np.int64,
                          int(counts.sum()))
        if ids.size and ids.min() < 0:  # facts not met before
            facts = list(chain.from_iterable(states))
            for j in np.flatnonzero(ids < 0).tolist():
                fid = get(facts[j])
                ids[j] = self._parse(facts[j]) if fid is None else fid
        plain, weights, present, k_ids, per_row, per = _layout(
            ids, counts, self._fact_cols, self._fact_probs, max(len(self._universe), 1))
        k_ids = k_ids.tolist()
        n_rows = len(per_row)
        if per >= 0:  # as many in every state: one zip
            rows_ids = list(zip(*[iter(k_ids)] * per)) if per else [()] * n_rows
        else:
            ends = np.cumsum(per_row).tolist()
            rows_ids = [tuple(k_ids[a:b]) for a, b in zip([0] + ends, ends)]
        keys = list(map(self._keys.get, rows_ids))
        if None in keys:
            keys = [self._key(ids) if key is None else key for ids, key in zip(rows_ids, keys)]

        def atoms(r: int) -> dict[int, float]:
            return {c: weights[r, c] for c in np.flatnonzero(present[r]).tolist()}

        return plain, keys, weights, atoms

    def _slot(self, circuit: Circuit) -> int:
        """``circuit``'s slot in the library (registered on first use)."""
        slot = getattr(circuit, "_slot", None)
        if slot is not None and slot[0] == self._generation:
            return slot[1]
        index = self._library.slot(circuit)
        circuit._slot = (self._generation, index)
        return index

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
                circuit = self._circuit(("seen", key, cols), atoms, fixed,
                                        uses=len(sub) if cols else 0)
                self._stats["seen_compilations"] += self._stats["compilations"] - before
            if circuit is DEFERRED:
                self._stats["deferred"] += len(sub)
                circuit = None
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

    def _path(self, pack: RulePack, atoms: Sequence[str], fixed: Sequence[tuple[str, float]],
              variant: str = "") -> Path:
        """``variant``: how a circuit other than the pack's whole one was compiled."""
        ident = "\n".join([str(self.FORMAT), problog.version.version, pack.sha256, *atoms, "--",
                           *(f"{p!r}::{a}" for a, p in fixed),
                           *(["--", variant] if variant else [])])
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
        """A circuit whose constants are finite numbers and whose indices are nodes. (Not
        probabilities, nor even non-negative: the trace folds constant arithmetic, and ProbLog
        weighs an annotated disjunction's choice 1 when false, so p + 1 is a constant above 1
        that the normalisation divides out, and 1 - (0.8 + 4 x 0.05) rounds to -2.2e-16.)"""
        const = arrays["const_val"]
        nodes = [arrays[k] for k in ("idx", "outputs", "bounds")]
        return bool(np.all(np.isfinite(const))
                    and all(a.size == 0 or (a.min() >= 0 and a.max() <= n_nodes) for a in nodes))

    def load(self, pack: RulePack, atoms: Sequence[str],
             fixed: Sequence[tuple[str, float]], variant: str = "") -> Circuit | None:
        """The cached circuit, verified (its digest, its constants and indices), else None:
        a cache is a folder anyone with access may have written, never trusted as it is."""
        path = self._path(pack, atoms, fixed, variant)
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
                  limits: Limits, variant: str = "") -> str | None:
        """The cause, if compiling this circuit exceeded limits at least as generous before."""
        path = self._path(pack, atoms, fixed, variant).with_suffix(".limit.json")
        try:
            seen = json.loads(path.read_text())
            if (limits.seconds <= float(seen["seconds"])
                    and limits.memory_mb <= int(seen["memory_mb"])):
                return f"{seen['cause']} limit ({seen['seconds']:g} s, {seen['memory_mb']} MB)"
        except (OSError, ValueError, KeyError, TypeError):
            pass
        return None

    def mark_limit(self, pack: RulePack, atoms: Sequence[str], fixed: Sequence[tuple[str, float]],
                   cause: str, limits: Limits, variant: str = "") -> None:
        """Remember that this circuit exceeded ``limits`` (``cause``: time or memory)."""
        path = self._path(pack, atoms, fixed, variant).with_suffix(".limit.json")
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
             c: Circuit, variant: str = "") -> None:
        path = self._path(pack, atoms, fixed, variant)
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
