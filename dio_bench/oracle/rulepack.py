"""Rule packs: one ProbLog file with world rules, label declarations and the input vocabulary.

A rule pack declares

* labels, as facts ``dio_label(Name, Indicator).`` — ``Name`` is a 0-arity atom the rules
  define (it is what the oracle queries), ``Indicator`` a number (−1 undesirable, +1 desirable);
* optionally its re-weightable inputs, as ``dio_input(Atom)`` facts or rules: a finite universe
  of ground atoms (e.g. every obstacle cell near the agent). The compiled engine compiles one
  circuit over the universe, in which an absent atom simply has weight 0;
* optionally its context inputs, as ``dio_key(Name/Arity)``: predicates with few distinct fact
  sets (the agent's move, walls nearby), for which the engine compiles one circuit per set.

Every declared input predicate is defined as possibly empty, so a step with no obstacle near
the agent is not ProbLog's ``UnknownClause``.

Loading validates the pack and raises :class:`~dio_bench.errors.RulePackError` naming file and
line for: a syntax error, no label, a label no rule defines, a non-numeric indicator, and a
probability outside [0, 1].
"""

from __future__ import annotations

import hashlib
import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from problog.engine import DefaultEngine
from problog.errors import ProbLogError
from problog.logic import AnnotatedDisjunction, Clause, Constant, Or, Term, Var
from problog.program import PrologString

from dio_bench.errors import RulePackError

#: seconds that grounding one program may take before it is taken for non-terminating
GROUNDING_LIMIT_S = 20.0


@dataclass(frozen=True)
class RulePack:
    """A validated rule pack: its text, labels (in declaration order) and input universe."""

    text: str
    source: str
    labels: dict[str, float]
    #: canonical text of every re-weightable input atom (``dio_input/1``; may be empty)
    inputs: tuple[str, ...]
    #: (name, arity) of the context input predicates (``dio_key/1``)
    keys: frozenset[tuple[str, int]]
    #: clauses that make every declared input predicate possibly empty
    input_guards: str
    #: (functor, arity) of every term in the pack; None if the pack builds goals dynamically
    #: (call/N, =.., findall, ...) so that no fact can be proven irrelevant
    mentioned: frozenset[tuple[str, int]] | None

    @property
    def sha256(self) -> str:
        """Content hash: part of a trial's identity in the results store."""
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def program_text(self) -> str:
        """The rules as ProbLog runs them: the pack plus the input-predicate guards."""
        return self.text + "\n" + self.input_guards

    @classmethod
    def from_file(cls, path: str | Path) -> "RulePack":
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as err:
            raise RulePackError(f"cannot read rule pack ({err.strerror})", str(path)) from None
        return cls.from_string(text, source=str(path))

    @classmethod
    def from_string(cls, text: str, source: str = "<string>") -> "RulePack":
        program = PrologString(text)
        try:
            clauses = list(program)
        except ProbLogError as err:
            raise RulePackError(_problog_message(err), source, _problog_line(err)) from None

        def line_of(term: Term) -> int | None:
            loc = getattr(term, "location", None)
            if loc is None:
                return None
            return program.lineno(loc[1] if isinstance(loc, tuple) else loc)[1]

        labels: dict[str, float] = {}
        label_lines: dict[str, int | None] = {}
        heads: set[tuple[str, int]] = set()
        for clause in clauses:
            for head, prob in _heads(clause):
                heads.add((head.functor, head.arity))
                if prob is not None:
                    _check_probability(prob, head, source, line_of(head) or line_of(clause))
            if _disjuncts(clause):
                total = sum(_number(h.probability) or 0.0 for h in _disjuncts(clause))
                if total > 1.0 + 1e-12:
                    raise RulePackError(
                        f"annotated disjunction probabilities sum to {total:g} > 1",
                        source, line_of(clause))
            if isinstance(clause, Term) and clause.functor == "dio_label" and clause.arity == 2:
                name, indicator = clause.args
                line = line_of(clause)
                if not (isinstance(name, Term) and name.arity == 0 and not isinstance(name, Constant)):
                    raise RulePackError(f"label name must be an atom, got {name}", source, line)
                value = _number(indicator)
                if value is None:
                    raise RulePackError(
                        f"indicator of label {name} is not a number: {indicator}", source, line)
                labels[name.functor] = value
                label_lines[name.functor] = line
        if not labels:
            raise RulePackError("no label declared (add facts dio_label(Name, Indicator).)", source)
        for name, line in label_lines.items():
            if (name, 0) not in heads:
                raise RulePackError(f"label {name} is declared but no rule defines it", source, line)

        inputs = _enumerate_inputs(text, source) if ("dio_input", 1) in heads else ()
        keys = set()
        for clause in clauses:
            if isinstance(clause, Term) and clause.functor == "dio_key" and clause.arity == 1:
                sig = clause.args[0]
                arity = _number(sig.args[1]) if sig.functor in ("/", "'/'") and sig.arity == 2 else None
                if arity is None or arity != int(arity) or sig.args[0].arity != 0:
                    raise RulePackError(f"dio_key expects Name/Arity, got {sig}", source,
                                        line_of(clause))
                keys.add((str(sig.args[0].functor), int(arity)))
        sigs = {(Term.from_string(a).functor, Term.from_string(a).arity) for a in inputs} | keys
        mentioned: set[tuple[str, int]] = set()
        for clause in clauses:
            head = clause.head if isinstance(clause, Clause) else clause
            if isinstance(head, Term) and head.functor in _DECLARATIONS:
                continue  # declaring an input does not make it matter to any label
            _collect(clause, mentioned)
        dynamic = any(sig in mentioned for sig in _DYNAMIC_GOALS)
        return cls(text=text, source=source, labels=labels, inputs=inputs,
                   keys=frozenset(keys), input_guards=_input_guards(sigs),
                   mentioned=None if dynamic else frozenset(mentioned))


def _disjuncts(clause: object) -> list[Term] | None:
    """The heads of an annotated disjunction (with or without a body), else None."""
    if isinstance(clause, AnnotatedDisjunction):
        return list(clause.heads)
    if isinstance(clause, Or):  # a body-less AD parses as a disjunction of facts
        return clause.to_list()
    return None


def _heads(clause: object) -> Iterator[tuple[Term, object]]:
    heads = _disjuncts(clause)
    if heads is not None:
        for h in heads:
            yield h, h.probability
    elif isinstance(clause, Clause):
        yield clause.head, clause.head.probability
    elif isinstance(clause, Term) and clause.functor not in (":-", "query", "evidence"):
        yield clause, clause.probability


def _number(term: object) -> float | None:
    if term is None:
        return None
    try:
        return float(term.compute_value()) if isinstance(term, Term) else float(term)
    except Exception:  # a symbolic term (e.g. t(_) for learning) is not a number
        return None


def _check_probability(prob: object, head: Term, source: str, line: int | None) -> None:
    value = _number(prob)
    if value is None:
        if isinstance(prob, Var) or (isinstance(prob, Term) and prob.functor == "dio_w"):
            return
        raise RulePackError(f"probability of {head.with_probability()} is not a number", source, line)
    if not 0.0 <= value <= 1.0:
        raise RulePackError(f"probability {value:g} of {head.with_probability()} is outside [0, 1]",
                            source, line)


def _enumerate_inputs(text: str, source: str) -> tuple[str, ...]:
    """All ground atoms X with dio_input(X) derivable from the pack, in canonical text form."""
    engine = DefaultEngine()
    try:
        with grounding_limit(source):
            db = engine.prepare(PrologString(text))
            answers = engine.query(db, Term("dio_input", None))
    except ProbLogError as err:
        raise RulePackError(f"dio_input: {_problog_message(err)}", source, _problog_line(err)) from None
    atoms = []
    for (atom,) in answers:
        if not atom.is_ground():
            raise RulePackError(f"dio_input({atom}) is not ground", source)
        atoms.append(str(atom))
    return tuple(sorted(set(atoms)))


_DECLARATIONS = {"dio_label", "dio_input", "dio_key"}
_DYNAMIC_GOALS = {("call", n) for n in range(1, 9)} | {
    ("=..", 2), ("functor", 3), ("findall", 3), ("findall", 4), ("forall", 2), ("assert", 1),
    ("assertz", 1), ("asserta", 1), ("retract", 1), ("aggregate_all", 3), ("subquery", 2),
    ("subquery", 3), ("consult", 1), ("use_module", 1), ("load_external", 1)}


def _collect(term: object, out: set[tuple[str, int]]) -> None:
    """Every (functor, arity) occurring anywhere in a clause (heads, bodies, arguments)."""
    stack = [term]
    while stack:
        t = stack.pop()
        if isinstance(t, AnnotatedDisjunction):
            stack.extend(t.heads)
            stack.append(t.body)
        elif isinstance(t, Term) and not isinstance(t, (Var, Constant)):
            out.add((str(t.functor), t.arity))
            stack.extend(t.args)


def _input_guards(sigs: set[tuple[str, int]]) -> str:
    """``p(_,..,_) :- fail.`` for every input predicate, so an empty step is not UnknownClause."""
    lines = []
    for functor, arity in sorted(sigs):
        args = ",".join("_" for _ in range(arity))
        lines.append(f"{functor}({args}) :- fail." if arity else f"{functor} :- fail.")
    return "\n".join(lines) + ("\n" if lines else "")


def _problog_line(err: Exception) -> int | None:
    loc = getattr(err, "location", None)
    if isinstance(loc, tuple) and len(loc) >= 2 and isinstance(loc[1], int):
        return loc[1]
    return None


def _problog_message(err: Exception) -> str:
    msg = getattr(err, "base_message", None) or str(err)
    return " ".join(str(msg).split())


@contextmanager
def grounding_limit(source: str, seconds: float | None = None) -> Iterator[None]:
    """Stop grounding that does not terminate (e.g. unbounded recursion) with a clear error.

    ProbLog has no step limit of its own; a real-time alarm works only in the main thread, so
    elsewhere only Python's recursion limit guards (and is turned into the same error).
    """
    seconds = GROUNDING_LIMIT_S if seconds is None else seconds
    use_alarm = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")

    def on_alarm(signum, frame):  # noqa: ARG001 - signal handler signature
        raise _GroundingTimeout()

    old = signal.signal(signal.SIGALRM, on_alarm) if use_alarm else None
    if use_alarm:
        # re-fire every half second: ProbLog may swallow the first interruption somewhere
        signal.setitimer(signal.ITIMER_REAL, seconds, 0.5)
    try:
        yield
    except _GroundingTimeout:
        raise RulePackError(
            f"grounding did not finish within {seconds:g} s (unbounded recursion?)", source) from None
    except RecursionError:
        raise RulePackError("grounding exceeded the recursion limit (unbounded recursion?)",
                            source) from None
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)


class _GroundingTimeout(BaseException):
    """A BaseException, so that no ``except Exception`` inside ProbLog can swallow it."""
