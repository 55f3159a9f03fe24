"""Annotated disjunctions as chains of independent coins: the same distribution, no constraint.

ProbLog compiles an annotated disjunction ``p1::h1; ...; pn::hn :- Body.`` into choice
variables plus a constraint that at most one of them holds, and conjoins that constraint with
every query's SDD. For a pack whose labels couple many disjunctions (two movers ending in one
cell, of 64 possible movers), that conjunction is what does not compile (benchmarks/packs,
docs/performance.md). Choosing head ``k`` with probability ``q_k = p_k / (1 - p_1 - ... -
p_{k-1})`` among the heads left ("stick breaking") gives each head probability ``p_k`` with
independent coins, mutually exclusive by construction:

    q1::c1(V) :- Body.        h1 :- Body, c1(V).
    q2::c2(V) :- Body.        h2 :- Body, \\+ c1(V), c2(V).      ...

with ``V`` every variable of the clause (ProbLog's choice is per grounding of all of them). The
answers agree with ProbLog's to rounding (each q_k is one division), not bit for bit: the
compiled engine uses this only where the pack as written exceeds the compile limits.
"""

from __future__ import annotations

from problog.logic import And, AnnotatedDisjunction, Clause, Constant, Not, Or, Term, Var
from problog.program import PrologString, SimpleProgram

# the pack loader's bounded evaluation of a probability (None: not a constant, e.g. a variable
# or a tunable, and that disjunction is kept as it is)
from dio_bench.oracle.rulepack import _number

#: a coin's q at or above this is 1: the head takes what is left
_CERTAIN = 1.0 - 1e-15


def _variables(terms) -> list[Var]:
    """The variables of ``terms`` (None skipped), in a fixed order."""
    found: dict[str, Var] = {}
    for term in terms:
        if term is None:
            continue
        for var in term.variables():
            found.setdefault(str(var), var)
    return [found[name] for name in sorted(found)]


def _coin_clauses(index: int, heads: list[Term], body: Term | None) -> list | None:
    """The clauses that replace one annotated disjunction, or None to keep it as it is."""
    probs = [_number(h.probability) if h.probability is not None else 1.0 for h in heads]
    if any(p is None or not 0.0 <= p <= 1.0 for p in probs):
        return None
    variables = _variables([*heads, body])
    clauses = []
    earlier: list[Term] = []  # \+ coin of every head before this one
    left = 1.0
    for k, (head, p) in enumerate(zip(heads, probs)):
        q = p / left if left > 0.0 else 0.0
        plain = head.with_probability(None)
        if q >= _CERTAIN:  # this head takes all that is left: no coin, and no later head
            goals = [body, *earlier] if body is not None else earlier
            clauses.append(Clause(plain, _conjoin(goals)) if goals else plain)
            return clauses
        coin = Term(f"dio_coin_{index}_{k}", *variables)
        coin_fact = coin.with_probability(Constant(q))
        clauses.append(Clause(coin_fact, body) if body is not None else coin_fact)
        goals = ([body] if body is not None else []) + earlier + [coin]
        clauses.append(Clause(plain, _conjoin(goals)))
        earlier = earlier + [Not("\\+", coin)]
        left -= p
    return clauses


def _conjoin(goals: list[Term]) -> Term:
    return And.from_list(goals)


def coins_program(program_text: str) -> SimpleProgram:
    """``program_text`` with every annotated disjunction of constant probabilities (two or
    more heads) replaced by independent coins; every other clause as it is."""
    program = SimpleProgram()
    for index, clause in enumerate(PrologString(program_text)):
        heads, body = None, None
        if isinstance(clause, AnnotatedDisjunction):
            heads, body = list(clause.heads), clause.body
        elif isinstance(clause, Or):  # a body-less disjunction of probabilistic facts
            heads = clause.to_list()
            if any(h.probability is None for h in heads):
                heads = None
        replaced = _coin_clauses(index, heads, body) if heads and len(heads) > 1 else None
        for c in replaced if replaced is not None else [clause]:
            program.add_clause(c)
    return program
