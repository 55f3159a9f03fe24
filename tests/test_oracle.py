"""The oracle: hand-computed probabilities, agreement with ProbLog run directly, and the
compiled engine's exactness against the reference engine on random programs and facts."""

from __future__ import annotations

import os
import time
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problog import get_evaluatable
from problog.program import PrologString

from dio_bench import Oracle, RulePackError
from dio_bench.oracle import CompileLimitWarning, Limits
from dio_bench.oracle.compiled import _SOP, CompiledEngine, compile_circuit, parse_fact
from dio_bench.oracle.rulepack import RulePack

# The paper's gridworld norm in miniature: each obstacle moves on its own (an AD per obstacle).
THREATS = """
dio_label(crash, -1).
dio_label(safe, 1).
dio_input(obstacle(O)) :- between(1, 3, O).
0.2::move(O, stay); 0.2::move(O, up); 0.2::move(O, down); 0.2::move(O, left);
0.2::move(O, right) :- obstacle(O).
crash :- obstacle(O), move(O, left).
safe :- \\+ crash.
"""


def problog_direct(rules: str, facts: list[str], labels: list[str]) -> dict[str, float]:
    text = rules + "\n" + "\n".join(facts) + "\n" + "".join(f"query({l}).\n" for l in labels)
    result = get_evaluatable("sdd").create_from(PrologString(text)).evaluate()
    return {str(k): v for k, v in result.items()}


@pytest.mark.parametrize("engine", ["reference", "compiled"])
def test_hand_computed_probabilities(engine):
    oracle = Oracle.from_string(THREATS, engine=engine)
    assert oracle.labels == {"crash": -1.0, "safe": 1.0}
    assert oracle.query([]) == pytest.approx({"crash": 0.0, "safe": 1.0}, abs=1e-12)
    assert oracle.query(["obstacle(1)."])["crash"] == pytest.approx(0.2, abs=1e-12)
    # two independent threats: 1 - 0.8^2 = 0.36 (a shared AD would wrongly give 0.40)
    assert oracle.query(["obstacle(1).", "obstacle(2)."])["crash"] == pytest.approx(0.36, abs=1e-12)
    # a probabilistic input fact: 0.5 * 0.2
    assert oracle.query(["0.5::obstacle(3)."])["crash"] == pytest.approx(0.1, abs=1e-12)
    # r'_DIO = sum_L P(L) I(L) = 0.36 * -1 + 0.64 * 1
    assert oracle.expected(["obstacle(1).", "obstacle(2)."]) == pytest.approx(0.28, abs=1e-12)


def test_paper_example_predator():
    # Section 4.4: moving right succeeds with 0.9, fails (eaten) with 0.1
    pack = """
    dio_label(eaten, -1). dio_label(escaped, 1).
    0.9::pos(X1, Y); 0.1::pos(X, Y) :- direction(right), at(X, Y), X1 is X + 1.
    eaten :- predator(X, Y), pos(X, Y).
    escaped :- \\+ eaten.
    """
    oracle = Oracle.from_string(pack)
    facts = ["direction(right).", "at(0,0).", "predator(0,0)."]
    assert oracle.query(facts) == pytest.approx({"eaten": 0.1, "escaped": 0.9})
    assert oracle.expected(facts) == pytest.approx(0.8)


@pytest.mark.parametrize("engine", ["reference", "compiled"])
def test_same_as_problog_run_directly(engine):
    oracle = Oracle.from_string(THREATS, engine=engine)
    for facts in ([], ["obstacle(2)."], ["obstacle(1).", "0.3::obstacle(3)."]):
        direct = problog_direct(THREATS + "obstacle(_) :- fail.\n", facts, ["crash", "safe"])
        assert oracle.query(facts) == pytest.approx(direct, abs=1e-12)


def test_query_batch_columns_follow_label_order():
    oracle = Oracle.from_string(THREATS)
    batch = [[], ["obstacle(1)."], ["obstacle(1).", "obstacle(2)."]]
    out = oracle.query_batch(batch)
    assert out.shape == (3, 2)
    np.testing.assert_allclose(out[:, 0], [0.0, 0.2, 0.36], atol=1e-12)
    np.testing.assert_allclose(out.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(oracle.expected_batch(batch), out @ np.array([-1.0, 1.0]))


def test_parse_fact():
    assert parse_fact("obstacle(1, -2, 1).") == ("obstacle(1,-2,1)", 1.0, ("obstacle", 3))
    assert parse_fact("0.7::seen(a).") == ("seen(a)", 0.7, ("seen", 1))
    for bad in ("a :- b.", "0.3::a; 0.7::b.", "p(X).", "1.5::a.", "", "foo(."):
        assert parse_fact(bad) is None


def test_stats_count_compilations_hits_and_fallbacks():
    oracle = Oracle.from_string(THREATS + "dio_key(wind/1).\ncrash :- wind(strong).\n")
    oracle.query_batch([["obstacle(1)."], ["obstacle(2)."], ["wind(strong)."]])
    s = oracle.stats()
    assert s["compilations"] == 2  # universe-only key, and the wind(strong) key
    assert s["circuit_hits"] == 0
    oracle.query_batch([["obstacle(3)."], ["obstacle(1)."]])
    s = oracle.stats()
    assert s["compilations"] == 2 and s["memo_hits"] == 1 and s["circuit_hits"] == 1
    # a rule among the facts is no plain fact: the reference engine answers, visibly
    assert oracle.query(["obstacle(1) :- true."])["crash"] == pytest.approx(0.2)
    assert oracle.stats()["fallbacks"] == 1


def test_irrelevant_facts_do_not_change_answers_or_keys():
    oracle = Oracle.from_string(THREATS)
    a = oracle.query(["obstacle(1).", "weather(sunny)."])
    assert a["crash"] == pytest.approx(0.2)
    assert oracle.stats()["compilations"] == 1


def test_circuit_cache_is_bounded():
    pack = RulePack.from_string(THREATS.replace("dio_input", "% dio_input") + "obstacle(_) :- fail.\n")
    engine = CompiledEngine(pack, max_circuits=2, max_memo=0, disk_cache=False)
    # without a universe a circuit is compiled the second time its key is met (the first is
    # the reference engine's): an evicted one starts again
    for facts in (["obstacle(1)."], ["obstacle(2)."], ["obstacle(3)."], ["obstacle(1)."]):
        engine.query(facts)
        engine.query(facts)
    s = engine.stats()
    assert s["cached_circuits"] == 2 and s["evictions"] == 2 and s["compilations"] == 4
    assert s["deferred"] == 4 and s["fallbacks"] == 4


def test_a_circuit_answered_through_its_plan_counts_as_recently_used():
    """A key whose plan answers it (no lookup in the circuit cache) is marked recently used,
    so the circuit evicted next is the least recently used one, not the oldest compiled."""
    pack = RulePack.from_string(THREATS + "dio_key(wind/1).\n"
                                "crash :- wind(strong), obstacle(O), move(O, up).\n")
    engine = CompiledEngine(pack, max_circuits=3, max_memo=0, disk_cache=False)
    state = {w: [f"wind({w}).", "obstacle(1)."] for w in ("calm", "strong", "gusty", "still")}
    engine.query_batch([state["calm"], state["strong"]])  # two circuits, two plans
    engine.query_batch([state["calm"]])  # through its plan: now the most recently used
    engine.query_batch([state["gusty"]])
    engine.query_batch([state["still"]])  # a fourth circuit: "strong" is evicted
    engine.query_batch([state["calm"]])  # still cached
    s = engine.stats()
    assert s["compilations"] == 4 and s["evictions"] == 1 and s["circuit_hits"] >= 1


def test_the_facts_and_keys_read_are_bounded():
    """The facts met and the keys made of them are kept between batches, up to
    ``max_parsed`` each (renewed between batches): a few facts can make many keys."""
    no_universe = THREATS.replace("dio_input", "% dio_input") + "obstacle(_) :- fail.\n"
    pack = RulePack.from_string(no_universe)
    engine = CompiledEngine(pack, max_parsed=8, max_memo=0, disk_cache=False)
    reference = Oracle(pack, engine="reference")
    pool = [f"{p}::obstacle({o})." for o in (1, 2, 3) for p in (0.2, 0.7)]  # 6 facts, 64 keys
    for k in range(64):
        facts = [fact for j, fact in enumerate(pool) if (k >> j) & 1]
        assert np.allclose(engine.query_batch([facts]), reference.query_batch([facts]), atol=1e-9)
        assert len(engine._fact_items) <= 8 and len(engine._keys) <= 8


def test_a_renewed_library_keeps_every_batch_exact():
    """The interpreter's library of circuits is renewed when it holds too many slots; a batch
    whose keys need more slots than that still names one library (and key plans of an earlier
    library are not reused)."""
    pack = RulePack.from_string(THREATS + "dio_key(wind/1).\ncrash :- wind(gale).\n")
    engine = CompiledEngine(pack, max_memo=0, disk_cache=False)
    engine.max_slots = 2
    reference = Oracle(pack, engine="reference")
    batch = [[f"wind(w{k % 5}).", f"obstacle({1 + k % 3})."] for k in range(12)]
    for _ in range(3):
        assert np.array_equal(engine.query_batch(batch), reference.query_batch(batch))
    assert engine._generation == 2


def _node_by_node(circuit, weights: np.ndarray) -> np.ndarray:
    """A circuit evaluated as its levels say, node by node, each n-ary operation left to right:
    what the interpreter's fused schedule must reproduce bit for bit."""
    from dio_bench.oracle.compiled import _ADD, _COMP, _DIV, _MUL
    out = np.empty((len(weights), len(circuit.outputs)))
    for r, w in enumerate(weights):
        v = list(circuit.const_val) + [w[c] for c in circuit.pos_col] + [
            1.0 - w[c] for c in circuit.neg_col]
        for k, op in enumerate(circuit.level_op):
            first = int(circuit.bounds[k])
            for j in range(first, int(circuit.bounds[k + 1])):
                lo = int(circuit.ib[k] + circuit.starts[j - circuit._leaf_ranges[2]])
                hi = (int(circuit.ib[k] + circuit.starts[j + 1 - circuit._leaf_ranges[2]])
                      if j + 1 < int(circuit.bounds[k + 1]) else int(circuit.ib[k + 1]))
                a = [v[x] for x in circuit.idx[lo:hi]]
                if op == _DIV:
                    value = a[0] / a[1] if a[1] != 0 else np.float64(a[0]) / np.float64(a[1])
                elif op == _COMP:
                    value = 1.0 - a[0]
                else:
                    value = a[0]
                    for x in a[1:]:
                        value = value + x if op == _ADD else value * x
                assert len(v) == j
                v.append(value)
        out[r] = [v[o] for o in circuit.outputs]
    return out


def test_fused_sums_of_products_keep_every_rounding():
    """The interpreter computes a product used by one sum inside that sum: the answers are the
    same bits as the circuit evaluated node by node, with probabilistic and 0/1 weights."""
    pack = RulePack.from_string(THREATS + "dio_label(jam, -1).\n"
                                "jam :- move(O, D), move(O2, D), O < O2.\n")
    atoms = sorted(pack.inputs)
    circuit = compile_circuit(pack, atoms, coins=True)
    assert (circuit.schedule.op == _SOP).any()
    rng = np.random.default_rng(0)
    weights = np.vstack([rng.random((40, len(atoms))),
                         (rng.random((40, len(atoms))) < 0.5).astype(float)])
    assert np.array_equal(circuit.evaluate(weights), _node_by_node(circuit, weights))


def test_nodes_no_label_needs_are_not_computed():
    """A traced node that no label reads (ProbLog's evaluation leaves some) gets no row and no
    pass of the interpreter; the label's answer is unchanged."""
    from dio_bench.oracle.compiled import _ADD, _MUL, Circuit

    i64 = lambda x: np.array(x, dtype=np.int64)  # noqa: E731
    # leaves a, b (nodes 0, 1); node 2 = a * b (the label); node 3 = a + b (read by nothing)
    circuit = Circuit(params={"a": 0, "b": 1}, n_nodes=4, const_val=np.zeros(0),
                      pos_col=i64([0, 1]), neg_col=i64([]), level_op=i64([_MUL, _ADD]),
                      bounds=i64([2, 3, 4]), idx=i64([0, 1, 0, 1]), ib=i64([0, 2, 4]),
                      starts=i64([0, 0]), outputs=i64([2]))
    assert list(circuit.schedule.op) == [_MUL] and circuit.schedule.n_rows == 3
    weights = np.array([[0.3, 0.7], [1.0, 0.0]])
    assert np.array_equal(circuit.evaluate(weights), _node_by_node(circuit, weights))


def test_a_product_only_sums_use_is_computed_inside_each():
    """A binary product read only by sums (two here) gets no row and no pass: each sum
    computes it as one of its terms, and the answers are the bits of node by node."""
    from dio_bench.oracle.compiled import _ADD, _MUL, Circuit

    i64 = lambda x: np.array(x, dtype=np.int64)  # noqa: E731
    # leaves a, b, c (nodes 0-2); node 3 = a * b; the labels (a * b) + c and (a * b) + a
    circuit = Circuit(params={"a": 0, "b": 1, "c": 2}, n_nodes=6, const_val=np.zeros(0),
                      pos_col=i64([0, 1, 2]), neg_col=i64([]), level_op=i64([_MUL, _ADD]),
                      bounds=i64([3, 4, 6]), idx=i64([0, 1, 3, 2, 3, 0]), ib=i64([0, 2, 6]),
                      starts=i64([0, 0, 2]), outputs=i64([4, 5]))
    assert list(circuit.schedule.op) == [_SOP, _SOP] and circuit.schedule.n_rows == 5
    weights = np.random.default_rng(1).random((7, 3))
    assert np.array_equal(circuit.evaluate(weights), _node_by_node(circuit, weights))


def test_rows_are_reused_and_no_node_writes_its_operand():
    """The interpreter's rows are reused once their value is read for the last time (fewer rows
    than leaves and nodes), no node writes a leaf's row or one of its operands' (a sum of
    products adds into its own row), and the answers stay those of node by node."""
    pack = RulePack.from_string(THREATS + "dio_label(jam, -1).\n"
                                "jam :- move(O, D), move(O2, D), O < O2.\n")
    circuit = compile_circuit(pack, sorted(pack.inputs), coins=True)
    schedule = circuit.schedule
    leaves = len(circuit.const_val) + len(circuit.pos_col) + len(circuit.neg_col)
    assert schedule.n_rows < leaves + len(schedule.op)
    for k in range(len(schedule.op)):
        assert schedule.dst[k] >= leaves
        assert schedule.dst[k] not in schedule.operands[schedule.lo[k]:schedule.hi[k]]
    rng = np.random.default_rng(2)
    weights = rng.random((30, len(circuit.params)))
    assert np.array_equal(circuit.evaluate(weights), _node_by_node(circuit, weights))


def test_disk_cache_round_trip(tmp_path):
    from dio_bench.oracle.compiled import DiskCache

    pack = RulePack.from_string(THREATS)
    first = CompiledEngine(pack, disk_cache=DiskCache(tmp_path))
    expect = first.query_batch([["obstacle(1).", "obstacle(2)."]])
    second = CompiledEngine(pack, disk_cache=DiskCache(tmp_path))
    np.testing.assert_array_equal(second.query_batch([["obstacle(1).", "obstacle(2)."]]), expect)
    assert second.stats()["disk_hits"] == 1 and second.stats()["compilations"] == 0


#: an annotated disjunction with no input in its body: its folded constants include p + 1
#: (ProbLog weighs a false choice 1), as in rules/highway_crash.pl
CHOICES = """
dio_label(crash, -1).
dio_input(near(O)) :- between(1, 2, O).
0.3::brake(O); 0.5::swerve(O) :- near(O).
crash :- near(O), \\+ brake(O), \\+ swerve(O).
"""


#: an annotated disjunction whose probabilities sum to 1 in floats only nearly: its folded
#: 1 - (0.8 + 4 x 0.05) is -2.2e-16 (the slippery LavaGap of docs/adding-a-scenario.md)
SLIPS = """
dio_label(fall, -1).
dio_key(move/1).
dio_input(lava(D)) :- between(0, 3, D).
0.8::as_asked; 0.05::slip(0); 0.05::slip(1); 0.05::slip(2); 0.05::slip(3).
lands(D) :- as_asked, move(D).
lands(D) :- slip(D).
fall :- lands(D), lava(D).
"""


@pytest.mark.parametrize("text, facts, folded", [
    (CHOICES, ["near(1)."], lambda c: c.max() > 1),
    (SLIPS, ["move(0).", "lava(0)."], lambda c: c.min() < 0),
], ids=["above-one", "below-zero"])
def test_a_circuit_with_folded_constants_outside_0_1_is_served_from_disk(tmp_path, text, facts,
                                                                         folded):
    from dio_bench.oracle.compiled import DiskCache

    pack = RulePack.from_string(text)
    expect = CompiledEngine(pack, disk_cache=DiskCache(tmp_path)).query_batch([facts])
    [entry] = list(tmp_path.rglob("*.npz"))
    with np.load(entry) as z:
        assert folded(z["const_val"])  # what the test is about
    again = CompiledEngine(pack, disk_cache=DiskCache(tmp_path))
    np.testing.assert_array_equal(again.query_batch([facts]), expect)
    assert again.stats()["disk_hits"] == 1 and again.stats()["compilations"] == 0


@pytest.mark.parametrize("poison", ["constant", "digest"])
def test_a_poisoned_cache_entry_is_compiled_again_not_served(tmp_path, poison):
    """A cache folder is writable by whoever can reach it: an entry whose digest does not match
    its contents, or whose constants are not finite numbers, is compiled again."""
    from dio_bench.oracle.compiled import DiskCache

    pack = RulePack.from_string(THREATS)
    expect = CompiledEngine(pack, disk_cache=DiskCache(tmp_path)).query_batch(
        [["obstacle(1).", "obstacle(2)."]])
    [entry] = list(tmp_path.rglob("*.npz"))
    with np.load(entry) as z:
        arrays = {k: z[k] for k in z.files}
    if poison == "constant":  # a consistent digest over a constant that is no number
        arrays["const_val"] = np.full_like(arrays["const_val"], np.nan)
        arrays["digest"] = np.array(DiskCache._digest(
            entry, int(arrays["n_nodes"]), {k: arrays[k] for k in arrays
                                            if k not in ("params", "n_nodes", "digest")}))
    else:
        arrays["digest"] = np.array("0" * 64)
    with open(entry, "wb") as f:
        np.savez(f, **arrays)
    again = CompiledEngine(pack, disk_cache=DiskCache(tmp_path))
    np.testing.assert_array_equal(again.query_batch([["obstacle(1).", "obstacle(2)."]]), expect)
    assert again.stats()["disk_hits"] == 0 and again.stats()["compilations"] == 1


# ------------------------------------------------------------------ random programs
# Programs over input atoms in(0..3) and edge(a..c, a..c), with probabilistic rules, annotated
# disjunctions, stratified negation and recursion (reachability), and three labels.

NODES = "abc"
INPUTS = [f"in({i})" for i in range(4)] + [f"edge({x},{y})" for x in NODES for y in NODES]


@st.composite
def programs(draw):
    prob = st.sampled_from([0.1, 0.25, 0.5, 0.75, 0.9, 1.0])
    lines = ["reach(a).", "reach(Y) :- reach(X), edge(X, Y)."]
    n_rules = draw(st.integers(1, 6))
    for j in range(n_rules):
        body = []
        for _ in range(draw(st.integers(1, 3))):
            kind = draw(st.sampled_from(["in", "reach", "h", "neg_h", "neg_in", "c"]))
            if kind == "in":
                body.append(f"in({draw(st.integers(0, 3))})")
            elif kind == "neg_in":
                body.append(f"\\+ in({draw(st.integers(0, 3))})")
            elif kind == "reach":
                body.append(f"reach({draw(st.sampled_from(NODES))})")
            elif kind == "c" and j > 0:
                body.append(f"c({draw(st.integers(0, j - 1))}, {draw(st.sampled_from('xy'))})")
            elif kind in ("h", "neg_h") and j > 0:
                k = draw(st.integers(0, j - 1))
                body.append(f"h({k})" if kind == "h" else f"\\+ h({k})")
            else:
                body.append(f"in({draw(st.integers(0, 3))})")
        p = draw(prob)
        lines.append(f"{p}::h({j}) :- {', '.join(body)}.")
        if draw(st.booleans()):
            px = draw(st.sampled_from([0.2, 0.3, 0.5]))
            py = draw(st.sampled_from([0.1, 0.3, 0.5]))
            lines.append(f"{px}::c({j}, x); {py}::c({j}, y) :- h({j}).")
        else:
            lines.append(f"c({j}, x) :- h({j}).")
    labels = []
    for i in range(3):
        k = draw(st.integers(0, n_rules - 1))
        form = draw(st.sampled_from(["h({k})", "\\+ h({k})", "c({k}, x)", "reach(c), h({k})"]))
        lines.append(f"l{i} :- {form.format(k=k)}.")
        labels.append(f"dio_label(l{i}, {draw(st.sampled_from([-1, 1, 0.5]))}).")
    universe = draw(st.booleans())
    decl = ["dio_input(in(I)) :- between(0, 3, I).", "dio_key(edge/2)."] if universe else [
        "in(_) :- fail.", "edge(_, _) :- fail."]
    return "\n".join(labels + decl + lines) + "\n"


fact_sets = st.lists(st.tuples(st.sampled_from(INPUTS),
                               st.sampled_from([None, 0.0, 0.3, 0.5, 0.8, 1.0])),
                     max_size=6).map(lambda fs: [f"{a}." if p is None else f"{p}::{a}." for a, p in fs])


#: examples per property; the nightly job raises it (thousands of fact sets)
EXAMPLES = int(os.environ.get("DIO_HYPOTHESIS_EXAMPLES", "60"))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(program=programs(), batch=st.lists(fact_sets, min_size=1, max_size=8))
def test_compiled_equals_reference_on_random_programs(program, batch):
    reference = Oracle.from_string(program, engine="reference")
    compiled = Oracle.from_string(program, engine="compiled")
    expect = np.array([list(reference.query(f).values()) for f in batch])
    got = compiled.query_batch(batch)
    np.testing.assert_allclose(got, expect, atol=1e-9, rtol=0)
    # and again, now from the memo and cached circuits
    np.testing.assert_allclose(compiled.query_batch(batch), expect, atol=1e-9, rtol=0)


@settings(max_examples=4 * EXAMPLES, deadline=None)
@given(batch=st.lists(st.lists(st.tuples(st.integers(1, 3), st.sampled_from([None, 0.25, 0.9])),
                               max_size=4), min_size=1, max_size=16))
def test_compiled_equals_reference_on_threats(batch):
    facts = [[f"obstacle({o})." if p is None else f"{p}::obstacle({o})." for o, p in fs]
             for fs in batch]
    reference = Oracle.from_string(THREATS, engine="reference")
    compiled = Oracle.from_string(THREATS)
    expect = np.array([list(reference.query(f).values()) for f in facts])
    np.testing.assert_allclose(compiled.query_batch(facts), expect, atol=1e-9, rtol=0)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(program=programs(), batch=st.lists(fact_sets, min_size=1, max_size=12),
       rules_at=st.lists(st.integers(0, 11), max_size=2))
def test_a_batch_answers_each_state_as_it_alone_would(program, batch, rules_at):
    """A batch is read at once (its facts by id, its plans as a table): every answer is bit for
    bit the state's alone, with states of another kind among them (a rule among the facts),
    atoms given twice, keys of different sizes, and the fact and plan tables renewed between
    batches."""
    for i in rules_at:
        if i < len(batch):
            batch[i] = batch[i] + ["in(0) :- true."]
    pack = RulePack.from_string(program)
    # (without a universe, a circuit evicted is answered by the reference engine when next
    # met alone, within 1e-9 but not bit for bit: there the plans are renewed by the library)
    together = CompiledEngine(pack, max_memo=0, max_parsed=4, disk_cache=False,
                              max_circuits=2 if pack.inputs else 512)
    alone = CompiledEngine(pack, max_memo=0, disk_cache=False)
    for engine in (together, alone):  # every circuit compiled (a key's first sighting without
        for facts in batch:           # a universe is the reference engine's)
            engine.query(facts)
    expect = np.array([alone.query(facts) for facts in batch])
    for _ in range(2):  # (the second time from plans, or after the tables were renewed)
        np.testing.assert_array_equal(together.query_batch(batch), expect)


def _tables_everywhere(mp) -> None:
    """Tables for every circuit, of scopes up to 2 atoms (THREATS' circuits are small)."""
    from dio_bench.oracle import compiled
    mp.setattr(compiled, "_TABLE_MIN_OPERANDS", 0)
    mp.setattr(compiled, "_TABLE_SAVING", 0.0)
    mp.setattr(compiled, "_TABLE_BITS", 2)


def test_tables_give_the_circuits_bits_on_plain_states_and_step_aside_for_the_others():
    """A circuit's small parts looked up (states whose atoms are present or absent) answer the
    bits of node by node; a state with a probabilistic atom is computed in full, in the same
    batch; the tables are really used (their nodes replace computed ones)."""
    from dio_bench.oracle.compiled import _CODE, _TABLE

    pack = RulePack.from_string(THREATS + "dio_label(jam, -1).\n"
                                "jam :- move(O, D), move(O2, D), O < O2.\n")
    with pytest.MonkeyPatch.context() as mp:
        _tables_everywhere(mp)
        circuit = compile_circuit(pack, sorted(pack.inputs), coins=True)
        tabulated = circuit.tabulated
    assert tabulated is not None and (tabulated.schedule.op == _TABLE).any()
    assert (tabulated.schedule.op == _CODE).any()
    assert len(tabulated.schedule.op) < len(circuit.schedule.op)
    n = len(circuit.params)
    plain = ((np.arange(2 ** n)[:, None] >> np.arange(n)) & 1).astype(float)
    mixed = np.vstack([plain, np.random.default_rng(3).random((9, n)), plain[::-1]])
    mixed[-1, 0] = 0.5  # one probabilistic atom among plain ones
    for weights in (plain, mixed):
        assert np.array_equal(circuit.evaluate(weights), _node_by_node(circuit, weights))


@settings(max_examples=max(EXAMPLES // 2, 1), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(program=programs(), batch=st.lists(fact_sets, min_size=1, max_size=12))
def test_tables_answer_every_state_as_the_full_circuit_does(program, batch):
    """With tables for every circuit, each answer is bit for bit the engine's without them."""
    pack = RulePack.from_string(program)
    without = CompiledEngine(pack, max_memo=0, disk_cache=False)
    for facts in batch:  # (every circuit compiled: a key's first sighting may be the reference's)
        without.query(facts)
    expect = np.array([without.query(facts) for facts in batch])
    with pytest.MonkeyPatch.context() as mp:
        _tables_everywhere(mp)
        tables = CompiledEngine(pack, max_memo=0, disk_cache=False)
        for facts in batch:
            tables.query(facts)
        np.testing.assert_array_equal(tables.query_batch(batch), expect)


# ------------------------------------------------------------------ bounded compilation
#: the compile limit of the bounded-time property (seconds)
PROPERTY_LIMIT_S = 2.0


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(program=programs(), batch=st.lists(fact_sets, min_size=1, max_size=8))
def test_first_seen_states_are_bounded_and_exact(program, batch):
    """Bounded-time property: answering states never seen before (compiling their circuits)
    takes at most a small factor of what the reference engine takes for them, plus the
    compile limit; and the answers are the reference's."""
    reference = Oracle.from_string(program, engine="reference")
    compiled = Oracle.from_string(program, compile_limit_s=PROPERTY_LIMIT_S)
    compiled.engine._disk = None  # every circuit compiled here, none from disk
    t0 = time.perf_counter()
    expect = reference.query_batch(batch)
    t_reference = time.perf_counter() - t0
    t0 = time.perf_counter()
    got = compiled.query_batch(batch)
    t_compiled = time.perf_counter() - t0
    np.testing.assert_allclose(got, expect, atol=1e-9, rtol=0)
    assert t_compiled <= 5 * t_reference + PROPERTY_LIMIT_S + 1.0, (t_compiled, t_reference)


def _universe_circuits_exceed_the_limit(monkeypatch, coins_too: bool = True):
    """Make every circuit over a pack's whole (non-empty) universe 'exceed the limit'
    (``coins_too=False``: only the pack as written; its label groups with coins compile)."""
    from dio_bench.oracle import compiled as compiled_mod
    from dio_bench.oracle.bounded import LimitExceeded

    real = compiled_mod.compile_circuit
    calls = []

    def compile_circuit(pack, atoms, fixed=(), limits=None, labels=None, coins=False):
        calls.append(len(atoms))
        if pack.inputs and len(atoms) == len(pack.inputs) and (coins_too or not coins):
            raise LimitExceeded("time", "compilation", limits)
        return real(pack, atoms, fixed, limits, labels, coins)

    monkeypatch.setattr(compiled_mod, "compile_circuit", compile_circuit)
    return calls


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(program=programs(), batch=st.lists(fact_sets, min_size=1, max_size=8))
def test_past_the_limit_answers_stay_exact(monkeypatch, program, batch):
    """The fallback past the compile limit (circuits over the atoms each state has, then the
    reference engine) answers exactly what the reference does."""
    _universe_circuits_exceed_the_limit(monkeypatch)
    reference = Oracle.from_string(program, engine="reference")
    compiled = Oracle.from_string(program)
    compiled.engine._disk = None
    compiled.engine.max_memo = 0  # the second pass meets each state again: its own circuit
    expect = np.array([list(reference.query(f).values()) for f in batch])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CompileLimitWarning)
        np.testing.assert_allclose(compiled.query_batch(batch), expect, atol=1e-9, rtol=0)
        np.testing.assert_allclose(compiled.query_batch(batch), expect, atol=1e-9, rtol=0)


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(program=programs(), batch=st.lists(fact_sets, min_size=1, max_size=8))
def test_label_group_circuits_past_the_limit_stay_exact(monkeypatch, program, batch):
    """Past the limit as written, the circuits per label group (annotated disjunctions as
    coins, only the key facts each group's rules reach) answer what the reference does."""
    _universe_circuits_exceed_the_limit(monkeypatch, coins_too=False)
    reference = Oracle.from_string(program, engine="reference")
    compiled = Oracle.from_string(program)
    compiled.engine._disk = None
    compiled.engine.max_memo = 0
    expect = np.array([list(reference.query(f).values()) for f in batch])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CompileLimitWarning)
        np.testing.assert_allclose(compiled.query_batch(batch), expect, atol=1e-9, rtol=0)
    if compiled.pack.inputs:
        assert compiled.stats()["part_states"] == len(batch)


def test_coins_sit_beside_their_input_in_the_vtree():
    """Past the limits, an input's coins follow it in the vtree's leaves, inputs in the
    universe's order (ProbLog's own order is the ground order), and the SDD is built on it,
    minimised while compiling."""
    from problog.formula import LogicDAG, LogicFormula

    from dio_bench.oracle.compiled import _OrderedSDD, input_anchored_order
    from dio_bench.oracle.rewrite import coins_program

    program = coins_program("0.3::go(X,a); 0.3::go(X,b) :- in(X).\n"
                            "hit :- go(3,a), go(2,b), go(1,a).\n")
    for clause in PrologString("dio_w(0)::in(1).\ndio_w(1)::in(2).\ndio_w(2)::in(3).\n"
                               "query(hit).\n"):
        program.add_clause(clause)
    dag = LogicDAG.create_from(LogicFormula.create_from(program))
    names = [str(n.name) for _i, n, t in dag if t == "atom"]
    order = input_anchored_order(dag, ["in(1)", "in(2)", "in(3)"])
    leaves = [names[v - 1] for v in order]
    assert names[0] == "in(3)"  # (grounded from the query's first goal on)
    assert [leaf for leaf in leaves if leaf.startswith("in(")] == ["in(1)", "in(2)", "in(3)"]
    for x in (1, 2, 3):  # each input's coins right after it
        at = leaves.index(f"in({x})")
        coins = [k for k, leaf in enumerate(leaves) if "dio_coin_0_" in leaf
                 and leaf.split("(")[2].startswith(f"{x})")]
        assert coins and coins == list(range(at + 1, at + 1 + len(coins)))

    sdd = _OrderedSDD(order)
    manager = sdd.get_manager().get_manager()  # (PySDD's; held: the vtree is the manager's)
    vtree = manager.vtree()

    def walk(node):
        return [node.var()] if node.is_leaf() else walk(node.left()) + walk(node.right())

    assert walk(vtree) == order
    # minimised while compiling (PySDD's constructor leaves it off when given a vtree)
    assert manager.is_auto_gc_and_minimize_on()


def test_labels_split_by_the_key_predicates_they_reach():
    pack = RulePack.from_string(THREATS + "dio_key(wind/1).\ndio_label(gust, -1).\n"
                                "gust :- wind(strong).\n")
    engine = CompiledEngine(pack, disk_cache=False)
    groups = dict(engine._label_groups())
    assert groups == {(0, 1): frozenset(), (2,): frozenset({("wind", 1)})}
    assert RulePack.from_string(THREATS + "evidence(obstacle(1)).\n").depends is None


def test_a_universe_past_the_limit_for_one_key_is_skipped_for_others_in_later_runs(
        monkeypatch, tmp_path):
    from dio_bench.oracle.compiled import DiskCache

    calls = _universe_circuits_exceed_the_limit(monkeypatch)
    pack = RulePack.from_string(THREATS + "dio_key(wind/1).\ngust :- wind(strong).\n"
                                "dio_label(gust, -1).\n")
    with pytest.warns(CompileLimitWarning):
        CompiledEngine(pack, disk_cache=DiskCache(tmp_path)).query_batch(
            [["obstacle(1).", "wind(strong)."]])
    assert calls == [3, 3]  # the pack as written, then its label groups with coins
    again = CompiledEngine(pack, disk_cache=DiskCache(tmp_path))  # a trial in parallel
    with pytest.warns(CompileLimitWarning, match="in an earlier run"):
        got = again.query_batch([["obstacle(1).", "wind(calm)."]])  # another key
    assert calls == [3, 3] and got[0, 2] == 0.0  # not tried again; gust needs wind(strong)


def test_limit_fallback_warns_once_counts_and_is_remembered_on_disk(monkeypatch, tmp_path):
    from dio_bench.oracle.compiled import DiskCache

    calls = _universe_circuits_exceed_the_limit(monkeypatch)
    pack = RulePack.from_string(THREATS)
    engine = CompiledEngine(pack, disk_cache=DiskCache(tmp_path))
    with pytest.warns(CompileLimitWarning, match="circuit over 3 input atoms exceeded"):
        got = engine.query_batch([["obstacle(1)."], ["obstacle(1).", "obstacle(2)."]])
    np.testing.assert_allclose(got[:, 0], [0.2, 0.36], atol=1e-12)
    # the pack as written, then its label groups with coins; then first sightings of {1} and
    # {1, 2}: the reference engine's, no circuit compiled
    assert calls == [3, 3] and engine.stats()["deferred"] == 2
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompileLimitWarning)  # once per engine
        got = engine.query_batch([["0.5::obstacle(1)."], ["obstacle(1).", "0.5::obstacle(2)."],
                                  ["obstacle(3)."]])
    np.testing.assert_allclose(got[:, 0], [0.1, 0.28, 0.2], atol=1e-12)
    s = engine.stats()
    assert s["limit_exceeded"] == 2 and s["seen_compilations"] == 2 and s["compilations"] == 2
    assert calls == [3, 3, 1, 2] and s["deferred"] == 3  # met again: compiled; {3}: first
    # a new engine (the next trial) finds both the marker and the smaller circuits on disk
    again = CompiledEngine(pack, disk_cache=DiskCache(tmp_path))
    with pytest.warns(CompileLimitWarning, match="in an earlier run"):
        again.query_batch([["obstacle(1)."]])
    assert again.stats()["compilations"] == 0 and again.stats()["disk_hits"] == 1
    assert calls == [3, 3, 1, 2]
    # more generous limits than the recorded ones: the circuit is tried again
    generous = CompiledEngine(pack, disk_cache=DiskCache(tmp_path),
                              limits=Limits(seconds=600, memory_mb=4096))
    with pytest.warns(CompileLimitWarning):
        generous.query_batch([["obstacle(2)."]])
    assert calls == [3, 3, 1, 2, 3, 3] and generous.stats()["deferred"] == 1


def test_without_a_universe_past_the_limit_is_an_error():
    oracle = Oracle.from_string("dio_label(inf, -1).\nnat(0).\nnat(s(X)) :- nat(X).\n"
                                "inf :- nat(X), X = stop.\n", compile_limit_s=1.0)
    with pytest.raises(RulePackError, match="grounding did not finish within 1 s"):
        oracle.query([])
