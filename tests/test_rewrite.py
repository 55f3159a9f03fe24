"""Annotated disjunctions as independent coins (dio_bench/oracle/rewrite.py): the same
distribution as ProbLog's own encoding, to rounding."""

from __future__ import annotations

import pytest
from problog import get_evaluatable
from problog.logic import AnnotatedDisjunction
from problog.program import PrologString

from dio_bench.oracle.rewrite import coins_program

PROGRAM = """
p(1). p(2). 0.6::q(2).
0.2::a(X); 0.3::b(X); 0.5::c(X) :- p(X), \\+ q(X).
0.5::d; 0.25::e.
0.0::f; 0.4::g; 0.6::h.
0.3::m(X, Y); 0.7::n(X, Y) :- p(X), p(Y).
x :- a(1), b(2).
y :- c(1); c(2).
z :- d, \\+ e.
w :- g, \\+ h.
v :- m(1, 2), n(2, 1), \\+ m(1, 1).
"""
QUERIES = ["x", "y", "z", "w", "v", "a(1)", "b(2)", "c(2)", "e", "f", "h", "n(2,2)"]


def _answers(program) -> dict[str, float]:
    result = get_evaluatable("sdd").create_from(program).evaluate()
    return {str(term): p for term, p in result.items()}


def test_coins_give_prologs_distribution():
    text = PROGRAM + "".join(f"query({q}).\n" for q in QUERIES)
    expect = _answers(PrologString(text))
    got = _answers(coins_program(text))
    assert set(got) == set(expect)
    for query, p in expect.items():
        assert got[query] == pytest.approx(p, abs=1e-12), query


def test_only_disjunctions_of_constant_probabilities_are_rewritten():
    text = "w(0.3). w(0.6).\nP::a(P); 0.1::b(P) :- w(P).\n0.5::c; 0.5::d.\nquery(a(0.3)).\n"
    program = coins_program(text)
    clauses = list(program)
    assert sum(isinstance(c, AnnotatedDisjunction) for c in clauses) == 1  # a(P)'s is kept
    assert any("dio_coin_" in str(c) for c in clauses)  # c; d became coins
    assert _answers(program) == pytest.approx(_answers(PrologString(text)), abs=1e-12)
