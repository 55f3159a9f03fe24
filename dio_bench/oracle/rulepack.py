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
line for: a syntax error, no label, a label no rule defines, a non-numeric indicator, a
probability outside [0, 1], and — unless the pack is loaded with ``trusted=True`` — any
directive or built-in that loads code, reads or writes files or does I/O
(:mod:`dio_bench.oracle.safety`).

``:- dio_include('other.pl').`` (alone on its line) inserts another file of the pack's own
directory; includes nest (bounded, no cycles, each file once), errors name the included file
and its line, and the content hash covers the expanded text.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

from problog.errors import ProbLogError
from problog.logic import AnnotatedDisjunction, Clause, Constant, Or, Term, Var
from problog.program import PrologString

from dio_bench.errors import DioError, RulePackError
from dio_bench.oracle import bounded
from dio_bench.oracle.bounded import LimitExceeded, Limits, WorkerError
from dio_bench.oracle.safety import check_untrusted, subterms

#: includes may nest this deep (a pack including a file including a file ... )
MAX_INCLUDE_DEPTH = 8
#: the largest rule pack read (its includes expanded: the shipped packs are a few KB), and the
#: longest clause: ProbLog's parser is quadratic in a clause's length (a 1 MB clause ran past
#: 300 s), so the bound on a clause bounds the parse
MAX_PACK_BYTES = 1 << 20
MAX_CLAUSE_CHARS = 16 << 10
#: a probability is a number, or arithmetic of numbers this small (evaluated here, bounded: an
#: unbounded power such as 7**(7**10) ran for minutes in the main process)
MAX_ARITHMETIC_NODES = 64
MAX_EXPONENT = 64


def read_bounded(path: Path, what: str = "rule pack") -> str:
    """A text file of at most :data:`MAX_PACK_BYTES` (``/dev/zero`` too: the read stops there)."""
    with open(path, "rb") as f:
        data = f.read(MAX_PACK_BYTES + 1)
    if len(data) > MAX_PACK_BYTES:
        raise OSError(0, f"larger than a {what} may be ({MAX_PACK_BYTES:,} bytes)")
    return data.decode("utf-8")


def _check_size(text: str, source: str) -> None:
    """Refuse a pack too large, or with a clause too long, before ProbLog parses it."""
    if len(text) > MAX_PACK_BYTES:
        raise RulePackError(f"{len(text):,} characters: larger than a rule pack may be "
                            f"({MAX_PACK_BYTES:,})", source)
    start = 0
    for m in _CLAUSE_END.finditer(text + "\n"):
        if m.start() - start > MAX_CLAUSE_CHARS:
            raise RulePackError(f"a clause of more than {MAX_CLAUSE_CHARS:,} characters",
                                source, text.count("\n", 0, start) + 1)
        start = m.end()


#: where a clause ends: a full stop before white space or the end (an approximation that
#: only has to bound the parse: a long quoted atom counts as part of its clause)
_CLAUSE_END = re.compile(r"\.(?=\s)")
#: an include directive, alone on its line: ``:- dio_include('file.pl').`` (a comment may follow)
_INCLUDE_LINE = re.compile(r"""^\s*:-\s*dio_include\(\s*(?:'([^'\\]*)'|"([^"\\]*)"|([a-z][A-Za-z0-9_]*))"""
                           r"""\s*\)\s*\.\s*(?:%.*)?$""")


@dataclass(frozen=True)
class RulePack:
    """A validated rule pack: its text, labels (in declaration order) and input universe."""

    #: the program: the file's text with every ``dio_include`` replaced by the included text
    #: (a pack without includes: exactly the file's text)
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
    #: loaded with ``trusted=True``: code loading and I/O were allowed (goes into provenance)
    trusted: bool = False
    #: the files included with ``dio_include``, in order (paths as resolved)
    includes: tuple[str, ...] = ()
    #: (file, line) of each line of :attr:`text`; None: every line is the pack's own
    line_map: tuple[tuple[str, int], ...] | None = field(default=None, repr=False, compare=False)
    #: per label, the (functor, arity) of everything its rules reach (an over-approximation);
    #: None where facts could matter to a label unseen (dynamic goals, evidence)
    depends: dict[str, frozenset[tuple[str, int]]] | None = field(default=None, repr=False,
                                                                   compare=False)

    @property
    def sha256(self) -> str:
        """Content hash: part of a trial's identity in the results store. It covers the
        included files (it is the hash of the expanded :attr:`text`); for a pack without
        includes it is the hash of the file's text."""
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def program_text(self) -> str:
        """The rules as ProbLog runs them: the pack plus the input-predicate guards."""
        return self.text + "\n" + self.input_guards

    def where(self, line: int | None) -> tuple[str, int | None]:
        """(file, line) of a line of :attr:`text` (of :attr:`program_text`)."""
        return _where(self.source, self.line_map, line)

    @classmethod
    def from_file(cls, path: str | Path, trusted: bool = False,
                  limits: Limits | None = None) -> "RulePack":
        """Load and validate a pack; its ``dio_include`` files are looked up beside it."""
        path = Path(path)
        try:
            text = read_bounded(path)
        except (OSError, UnicodeDecodeError) as err:
            reason = getattr(err, "strerror", None) or "not UTF-8 text"
            raise RulePackError(f"cannot read rule pack ({reason})", str(path)) from None
        return cls.from_string(text, source=str(path), trusted=trusted, include_dir=path.parent,
                               limits=limits)

    @classmethod
    def from_string(cls, text: str, source: str = "<string>", trusted: bool = False,
                    include_dir: str | Path | None = None,
                    limits: Limits | None = None) -> "RulePack":
        """Validate a pack given as text. ``include_dir``: where its ``dio_include`` files are
        (none: a pack with includes is refused). ``trusted=False`` refuses code loading and
        I/O (:mod:`dio_bench.oracle.safety`)."""
        try:
            return cls._load(text, source, trusted, include_dir, limits)
        except DioError:
            raise
        except RecursionError:
            raise RulePackError("the pack nests terms too deeply to be read", source) from None
        except Exception as err:  # noqa: BLE001 - e.g. a parser crash on garbage: one line
            raise RulePackError(f"cannot read rule pack ({type(err).__name__}: "
                                f"{' '.join(str(err).split())})", source) from None

    @classmethod
    def _load(cls, text: str, source: str, trusted: bool, include_dir: str | Path | None,
              limits: Limits | None) -> "RulePack":
        limits = limits or Limits.resolve()
        _check_size(text, source)
        line_map: tuple[tuple[str, int], ...] | None = None
        includes: tuple[str, ...] = ()
        if "dio_include" in text:  # (only then: a pack without includes is read once)
            top = [os.path.realpath(source)] if os.path.isfile(source) else []
            seen: dict[str, tuple[str, int]] = {}
            text, lines, found = _expand(text, source, include_dir, top, seen)
            if found:
                line_map, includes = tuple(lines), tuple(found)
                _check_size(text, source)  # (again: the includes expanded)

        def where(line: int | None) -> tuple[str, int | None]:
            return _where(source, line_map, line)

        program = PrologString(text)
        try:
            clauses = list(program)
        except ProbLogError as err:
            raise RulePackError(_problog_message(err), *where(_problog_line(err))) from None

        def line_of(term: object) -> int | None:
            return _line_of(program, term)

        def fail(message: str, term: object, clause: object = None) -> None:
            raise RulePackError(message, *where(line_of(term) or line_of(clause)))

        labels: dict[str, float] = {}
        label_lines: dict[str, int | None] = {}
        heads: set[tuple[str, int]] = set()
        for clause in clauses:
            for head, prob in _heads(clause):
                heads.add((head.functor, head.arity))
                if prob is not None:
                    _check_probability(prob, head, where(line_of(head) or line_of(clause)))
            if _disjuncts(clause):
                total = sum(_number(h.probability) or 0.0 for h in _disjuncts(clause))
                if total > 1.0 + 1e-12:
                    fail(f"annotated disjunction probabilities sum to {total:g} > 1", clause)
            if isinstance(clause, Term) and clause.functor == "dio_label" and clause.arity == 2:
                name, indicator = clause.args
                if not (isinstance(name, Term) and name.arity == 0 and not isinstance(name, Constant)):
                    fail(f"label name must be an atom, got {name}", clause)
                value = _number(indicator)
                if value is None:
                    fail(f"indicator of label {name} is not a number: {indicator}", clause)
                labels[name.functor] = value
                label_lines[name.functor] = line_of(clause)
        if not trusted:
            check_untrusted(clauses, heads, fail)
        if not labels:
            raise RulePackError("no label declared (add facts dio_label(Name, Indicator).)", source)
        for name, line in label_lines.items():
            if (name, 0) not in heads:
                raise RulePackError(f"label {name} is declared but no rule defines it",
                                    *where(line))

        inputs = (_enumerate_inputs(text, source, trusted, limits, where)
                  if ("dio_input", 1) in heads else ())
        keys = set()
        for clause in clauses:
            if isinstance(clause, Term) and clause.functor == "dio_key" and clause.arity == 1:
                sig = clause.args[0]
                arity = _number(sig.args[1]) if sig.functor in ("/", "'/'") and sig.arity == 2 else None
                if arity is None or arity != int(arity) or sig.args[0].arity != 0:
                    fail(f"dio_key expects Name/Arity, got {sig}", clause)
                keys.add((str(sig.args[0].functor), int(arity)))
        sigs = {(Term.from_string(a).functor, Term.from_string(a).arity) for a in inputs} | keys
        mentioned: set[tuple[str, int]] = set()
        for clause in clauses:
            head = clause.head if isinstance(clause, Clause) else clause
            if isinstance(head, Term) and head.functor in _DECLARATIONS:
                continue  # declaring an input does not make it matter to any label
            _collect(clause, mentioned)
        dynamic = any(sig in mentioned for sig in _DYNAMIC_GOALS)
        coupled = dynamic or ("evidence", 1) in mentioned or ("evidence", 2) in mentioned
        return cls(text=text, source=source, labels=labels, inputs=inputs,
                   keys=frozenset(keys), input_guards=_input_guards(sigs),
                   mentioned=None if dynamic else frozenset(mentioned), trusted=trusted,
                   includes=includes, line_map=line_map,
                   depends=None if coupled else _label_dependencies(clauses, labels))


def _label_dependencies(clauses: list, labels: dict[str, float]
                        ) -> dict[str, frozenset[tuple[str, int]]]:
    """Per label, every (functor, arity) reachable from it through rule bodies: what its
    probability can depend on (terms in arguments count too, so this over-approximates)."""
    graph: dict[tuple[str, int], set[tuple[str, int]]] = {}
    for clause in clauses:
        body = getattr(clause, "body", None)
        used: set[tuple[str, int]] = set()
        if body is not None:
            _collect(body, used)
        for head, _prob in _heads(clause):
            graph.setdefault((str(head.functor), head.arity), set()).update(used)
    depends = {}
    for label in labels:
        seen, todo = {(label, 0)}, [(label, 0)]
        while todo:
            for sig in graph.get(todo.pop(), ()):
                if sig not in seen:
                    seen.add(sig)
                    todo.append(sig)
        depends[label] = frozenset(seen)
    return depends


def _line_of(program: PrologString, term: object) -> int | None:
    loc = getattr(term, "location", None)
    offset = loc[1] if isinstance(loc, tuple) and len(loc) > 1 else loc
    if not isinstance(offset, int):
        return None
    try:
        return program.lineno(offset)[1]
    except (IndexError, TypeError, ValueError):
        return None


def _where(source: str, line_map, line: int | None) -> tuple[str, int | None]:
    if line is None or line_map is None:
        return source, line
    if 1 <= line <= len(line_map):
        return line_map[line - 1]
    return source, None


# ------------------------------------------------------------------ dio_include
def _expand(text: str, source: str, include_dir: str | Path | None, chain: list[str],
            seen: dict[str, tuple[str, int]]) -> tuple[str, list[tuple[str, int]], list[str]]:
    """``text`` with its includes expanded (recursively): (text, (file, line) per line, the
    included files). Includes are only file names in ``include_dir``; each file once."""
    _check_size(text, source)
    program = PrologString(text)
    try:
        clauses = list(program)
    except ProbLogError as err:
        raise RulePackError(_problog_message(err), source, _problog_line(err)) from None
    lines = text.split("\n")
    directives: dict[int, str] = {}
    for clause in clauses:
        directive = (isinstance(clause, Clause) and isinstance(clause.head, Term)
                     and clause.head.functor == "_directive")
        for term in subterms(clause):
            if term.functor != "dio_include":
                continue
            line = _line_of(program, term) or _line_of(program, clause)
            match = _INCLUDE_LINE.match(lines[line - 1]) if line else None
            if not (directive and term is clause.body and term.arity == 1 and match):
                raise RulePackError("dio_include is a directive, alone on its line: "
                                    ":- dio_include('file.pl').", source, line)
            directives[line] = next(g for g in match.groups() if g is not None)
    if not directives:
        return text, [(source, i) for i in range(1, len(lines) + 1)], []
    out_lines: list[str] = []
    out_map: list[tuple[str, int]] = []
    found: list[str] = []
    for i, line in enumerate(lines, 1):
        name = directives.get(i)
        if name is None:
            out_lines.append(line)
            out_map.append((source, i))
            continue
        path, real = _resolve_include(name, source, i, include_dir, chain, seen)
        seen[real] = (source, i)
        try:
            sub = read_bounded(Path(real), "included file")
        except (OSError, UnicodeDecodeError) as err:
            reason = getattr(err, "strerror", None) or "not UTF-8 text"
            raise RulePackError(f"cannot read included file {name} ({reason})", source, i) from None
        sub_text, sub_map, sub_found = _expand(sub, str(path), include_dir, chain + [real], seen)
        sub_lines = sub_text.split("\n")
        if sub_lines and sub_lines[-1] == "":  # the included file's final newline
            sub_lines, sub_map = sub_lines[:-1], sub_map[:-1]
        out_lines.extend(sub_lines)
        out_map.extend(sub_map)
        found.extend([str(path)] + sub_found)
    return "\n".join(out_lines), out_map, found


def _resolve_include(name: str, source: str, line: int, include_dir: str | Path | None,
                     chain: list[str], seen: dict[str, tuple[str, int]]) -> tuple[Path, str]:
    def fail(message: str):
        raise RulePackError(message, source, line)

    if include_dir is None:
        fail("dio_include needs the pack's directory: load the pack with from_file "
             "(or pass include_dir)")
    if (not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name
            or os.sep in name or (os.altsep and os.altsep in name)):
        fail(f"dio_include takes the name of a file beside the pack, not a path: {name!r}")
    path = Path(include_dir) / name
    if not path.exists() and not name.endswith(".pl") and path.with_name(name + ".pl").exists():
        path = path.with_name(name + ".pl")
    real = os.path.realpath(path)
    if os.path.dirname(real) != os.path.realpath(include_dir):
        fail(f"included file {name} resolves outside the pack's directory (a symlink?)")
    if not os.path.isfile(real):
        fail(f"included file {name} does not exist in {include_dir}")
    if real in chain:
        cycle = " -> ".join(os.path.basename(p) for p in chain[chain.index(real):] + [real])
        fail(f"include cycle: {cycle}")
    if real in seen:
        first = "{}:{}".format(*seen[real])
        fail(f"{name} is already included (at {first}); each file is included once")
    if len(chain) >= MAX_INCLUDE_DEPTH:
        fail(f"includes nest deeper than {MAX_INCLUDE_DEPTH} files")
    return path, real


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


#: the functions a probability may use (each bounded: math raises where it would overflow)
_FUNCTIONS = {"exp": math.exp, "log": math.log, "sqrt": math.sqrt, "abs": abs}


class _NotPlain(Exception):
    """A term that is not bounded arithmetic of numbers."""


def _evaluate(term: object, budget: list[int]) -> float:
    """A probability's bounded arithmetic: numbers, + - * /, small powers, exp, log, sqrt, abs."""
    budget[0] -= 1
    if budget[0] < 0 or not isinstance(term, Term):
        raise _NotPlain
    if isinstance(term, Constant):
        value = term.value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise _NotPlain
    args = [_evaluate(a, budget) for a in term.args]
    op = str(term.functor).strip("'")
    try:
        if op == "-" and len(args) == 1:
            return -args[0]
        if op == "+" and len(args) == 1:
            return args[0]
        if op in _FUNCTIONS and len(args) == 1:
            return float(_FUNCTIONS[op](args[0]))
        if len(args) == 2:
            a, b = args
            if op == "+":
                return a + b
            if op == "-":
                return a - b
            if op == "*":
                return a * b
            if op == "/":
                return a / b
            if op in ("**", "^") and abs(b) <= MAX_EXPONENT and abs(a) <= 1e6:
                return float(a ** b)
    except (ArithmeticError, ValueError):
        raise _NotPlain from None
    raise _NotPlain


def _number(term: object) -> float | None:
    if term is None:
        return None
    if not isinstance(term, Term):
        try:
            return float(term)
        except (TypeError, ValueError):
            return None
    try:
        value = _evaluate(term, [MAX_ARITHMETIC_NODES])
    except (_NotPlain, RecursionError):  # a symbolic term (e.g. t(_) for learning), or worse
        return None
    return value if math.isfinite(value) else None


def _check_probability(prob: object, head: Term, where: tuple[str, int | None]) -> None:
    value = _number(prob)
    if value is None:
        if isinstance(prob, Var) or (isinstance(prob, Term) and prob.functor == "dio_w"):
            return
        raise RulePackError(f"probability of {head.with_probability()} is not a number", *where)
    if not 0.0 <= value <= 1.0:
        raise RulePackError(f"probability {value:g} of {head.with_probability()} is outside [0, 1]",
                            *where)


def _enumerate_inputs(text: str, source: str, trusted: bool, limits: Limits,
                     where: Callable[[int | None], tuple[str, int | None]]) -> tuple[str, ...]:
    """All ground atoms X with dio_input(X) derivable from the pack, in canonical text form
    (ProbLog runs in a bounded worker: :mod:`dio_bench.oracle.bounded`)."""
    try:
        reply, _ = bounded.run({"op": "inputs", "program": text, "trusted": trusted}, limits)
    except LimitExceeded as err:
        raise RulePackError(f"dio_input: {err}", source) from None
    except WorkerError as err:
        raise RulePackError(f"dio_input: {err}", *where(err.line)) from None
    atoms = []
    for atom, ground in reply["atoms"]:
        if not ground:
            raise RulePackError(f"dio_input({atom}) is not ground", source)
        atoms.append(atom)
    return tuple(sorted(set(atoms)))


_DECLARATIONS = {"dio_label", "dio_input", "dio_key"}
_DYNAMIC_GOALS = {("call", n) for n in range(1, 9)} | {
    ("=..", 2), ("functor", 3), ("findall", 3), ("findall", 4), ("forall", 2), ("assert", 1),
    ("assertz", 1), ("asserta", 1), ("retract", 1), ("aggregate_all", 3), ("subquery", 2),
    ("subquery", 3), ("consult", 1), ("use_module", 1), ("load_external", 1)}


def _collect(term: object, out: set[tuple[str, int]]) -> None:
    """Every (functor, arity) occurring anywhere in a clause (heads, bodies, arguments)."""
    out.update((str(t.functor), t.arity) for t in subterms(term))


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
