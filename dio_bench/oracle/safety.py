"""Rule packs are data: what an untrusted pack may not do, checked twice.

ProbLog is a Prolog, and a Prolog program can load code and do I/O: ``:- use_module('x.py')``
imports (runs) a Python file, ``consult/1`` reads any file, ``write/1`` prints, ``subquery/2``
starts a nested inference. A rule pack is meant to be data (rules and probabilities), so an
*untrusted* pack (the default) may use none of that:

1. **Statically**, when the pack is loaded (:func:`check_untrusted`): every clause and directive
   is walked; a refused built-in in goal position (a directive, a rule body, or a goal argument
   of a control construct or meta-call: ``\\+ G``, ``findall(_, G, _)``, ``call(G, ...)``,
   ``maplist(G, ...)`` ...) is a :class:`~dio_bench.errors.RulePackError` naming file and line,
   before ProbLog runs anything. The code-loading built-ins are refused wherever they occur in
   a clause, even as data (``G = consult(f), call(G)``).
2. **At run time** (:func:`make_engine`): the ProbLog engine that grounds an untrusted pack has
   the refused built-ins replaced by ones that raise an error. Goals built dynamically
   (``G =.. [consult, F], call(G)``, atoms assembled with ``atom_concat``/``concat``) cannot be
   found statically in general; they reach the replacement and fail with a clear error instead
   of loading anything. So ``call/N``, ``=..`` and ``findall`` stay usable in untrusted packs.

``trusted=True`` (``RulePack.from_file(path, trusted=True)``) lifts both checks.

The list is derived from the built-ins of the installed ProbLog (``problog/engine_builtin.py``,
``problog/library``): see :data:`CODE_LOADING`, :data:`PROBLOG_IO` and :data:`PROLOG_IO`.
``use_module(library(Name))`` stays allowed for the ProbLog libraries in
:data:`ALLOWED_LIBRARIES`, which are pure Prolog or ProbLog's own side-effect-free Python
(``lists.py``, ``string.py``); not ``db`` (reads CSV and SQLite files), ``assert`` and
``record`` (mutate the program while it is grounded), ``aproblog`` (replaces the semiring: no
exact probabilities any more) nor ``nlp4plp`` (consults further files).

Independently of trust, every engine re-raises ``MemoryError`` and ``RecursionError`` from
``try_call/N`` (ProbLog's version swallows every exception, which under a memory limit could
silently change an answer).
"""

from __future__ import annotations

from typing import Callable, Iterator

from problog.engine import DefaultEngine
from problog.engine_builtin import (
    _builtin_call,
    _builtin_use_module,
    _builtin_use_module2,
    _builtin_use_module2_scope,
    _use_module,
)
from problog.engine_stack import BooleanBuiltIn
from problog.errors import GroundingError
from problog.logic import AnnotatedDisjunction, Clause, Constant, Term, Var

#: ProbLog libraries an untrusted pack may load with ``:- use_module(library(Name)).``
ALLOWED_LIBRARIES = frozenset({
    "builtin", "lists", "apply", "aggregate", "string", "cut", "control", "collect", "scope"})
#: the files those libraries load themselves (ProbLog's own Python for lists and strings)
_LIBRARY_FILES = frozenset({f"{name}.pl" for name in ALLOWED_LIBRARIES} | {"lists.py", "string.py"})

#: loading code or reading files: refused wherever they occur in a clause (even as data)
CODE_LOADING = frozenset({
    ("consult", 1), ("_consult", 2), ("use_module", 1), ("use_module", 2), ("_use_module", 2),
    ("_use_module", 3), ("ensure_loaded", 1), ("load_external", 1), ("call_external", 2),
    ("load_files", 1), ("load_files", 2), ("include", 1), ("initialization", 1),
    ("initialization", 2),
})

#: ProbLog built-ins that do I/O, read the process's state or start nested inference
PROBLOG_IO = frozenset(
    {(name, n) for name in ("write", "writenl", "writeln", "debugprint") for n in range(1, 10)}
    | {("nl", 0), ("dbg_printdb", 0), ("print_state", 0), ("probabilityX", 1),
       ("cmd_args", 1), ("trace", 0), ("notrace", 0),
       ("subquery", 2), ("subquery", 3), ("subquery", 5),
       ("subquery_in_scope", 3), ("subquery_in_scope", 4), ("subquery_in_scope", 6),
       (".", 2)})  # [File] as a goal is consult/1

#: standard Prolog I/O that ProbLog does not implement: refused as goals (a clear error at load
#: time rather than an unknown clause later) unless the pack defines the predicate itself
PROLOG_IO = frozenset({
    ("open", 3), ("open", 4), ("close", 1), ("close", 2), ("read", 1), ("read", 2),
    ("read_term", 2), ("read_term", 3), ("see", 1), ("seen", 0), ("tell", 1), ("told", 0),
    ("append", 1), ("format", 1), ("format", 2), ("format", 3), ("print", 1), ("print", 2),
    ("writeq", 1), ("writeq", 2), ("write_canonical", 1), ("write_term", 2), ("write_term", 3),
    ("put_char", 1), ("put_char", 2), ("get_char", 1), ("get_char", 2), ("flush_output", 0),
    ("flush_output", 1), ("current_input", 1), ("current_output", 1), ("set_input", 1),
    ("set_output", 1), ("halt", 0), ("halt", 1), ("shell", 0), ("shell", 1), ("shell", 2),
    ("system", 1), ("getenv", 2), ("setenv", 2), ("exists_file", 1), ("delete_file", 1),
    ("absolute_file_name", 2), ("absolute_file_name", 3), ("tmp_file", 2),
    ("process_create", 3),
})

#: control constructs and meta-calls: (name, arity) -> positions of goal arguments and of
#: closure arguments (goals that get more arguments when called)
_GOAL_ARGS: dict[tuple[str, int], tuple[tuple[int, ...], tuple[int, ...]]] = {
    (",", 2): ((0, 1), ()), (";", 2): ((0, 1), ()), ("->", 2): ((0, 1), ()),
    ("*->", 2): ((0, 1), ()), ("\\+", 1): ((0,), ()), ("not", 1): ((0,), ()),
    ("once", 1): ((0,), ()), ("forall", 2): ((0, 1), ()), ("findall", 3): ((1,), ()),
    ("findall", 4): ((1,), ()), ("all", 3): ((1,), ()), ("all_or_none", 3): ((1,), ()),
    ("aggregate_all", 3): ((1,), ()), ("aggregate_all", 4): ((2,), ()), (":", 2): ((1,), ()),
    ("on_fail", 2): ((0, 1), ()), ("=>", 2): ((0,), ()), ("possible", 1): ((0,), ()),
    ("call", 1): ((0,), ()), ("call_nc", 1): ((0,), ()), ("try_call", 1): ((0,), ()),
    ("call_in_scope", 2): ((1,), ()),
}
for _n in range(2, 10):
    for _name in ("call", "call_nc", "try_call"):
        _GOAL_ARGS[(_name, _n)] = ((), (0,))
    _GOAL_ARGS[("call_in_scope", _n + 1)] = ((), (1,))
for _name, _arities in (("maplist", range(2, 7)), ("include", (3,)), ("exclude", (3,)),
                        ("partition", (4,)), ("foldl", range(4, 8)), ("cut", (1, 2))):
    for _n in _arities:
        _GOAL_ARGS[(_name, _n)] = ((), (0,))


class RefusedBuiltin(GroundingError):
    """An untrusted rule pack reached a built-in that loads code or does I/O."""


def _refusal(name: str, arity: int) -> str:
    if (name, arity) in CODE_LOADING or (name, arity) == (".", 2):
        what = "loads code or reads files"
    elif name.startswith("subquery"):
        what = "starts a nested inference"
    else:
        what = "does I/O"
    shown = "[File] (consult)" if name == "." else f"{name}/{arity}"
    return (f"{shown} {what}: rule packs are data (load a pack you trust with trusted=True)")


def _library_name(filename: object) -> str | None:
    """``library(lists)`` -> ``"lists"``; None for anything else."""
    if isinstance(filename, Term) and filename.functor == "library" and filename.arity == 1:
        arg = filename.args[0]
        if isinstance(arg, Term) and arg.arity == 0:
            return str(arg.functor).strip("'\"")
    return None


def allowed_library(filename: object) -> bool:
    name = _library_name(filename)
    return name is not None and (name in ALLOWED_LIBRARIES or name in _LIBRARY_FILES)


# ------------------------------------------------------------------ static check
def _name(functor: object) -> str:
    """A functor's name as Prolog reads it: ``'use_module'`` is ``use_module``."""
    name = str(functor)
    return name[1:-1] if len(name) >= 2 and name[0] == name[-1] == "'" else name


def refused_goals(clause: object) -> Iterator[tuple[Term, str]]:
    """(term, reason) for every refused built-in in a clause (see the module docstring)."""
    for term in subterms(clause):
        sig = (_name(term.functor), term.arity)
        if sig in CODE_LOADING:
            if sig[0] == "use_module" and allowed_library(term.args[0]):
                continue
            yield term, _refusal(*sig)
    for goal, closure in _body_goals(clause):
        sig = (_name(goal.functor), goal.arity)
        if closure:  # called with more arguments: judged by its name
            refused = sorted(s for s in CODE_LOADING | PROBLOG_IO | PROLOG_IO
                             if s[0] == sig[0] and s[1] > sig[1])
            if refused:
                yield goal, _refusal(*refused[0]) + ("|standard" if refused[0] in PROLOG_IO else "")
        elif sig in PROBLOG_IO:
            yield goal, _refusal(*sig)
        elif sig in PROLOG_IO:
            yield goal, _refusal(*sig) + "|standard"


def subterms(term: object) -> Iterator[Term]:
    """Every compound or atom (not variables, not numbers) in a clause, heads and bodies."""
    stack = [term]
    while stack:
        t = stack.pop()
        if isinstance(t, AnnotatedDisjunction):
            stack.extend(t.heads)
            stack.append(t.body)
        elif isinstance(t, Clause):
            stack.extend((t.head, t.body))
        elif isinstance(t, Term) and not isinstance(t, (Var, Constant)):
            yield t
            stack.extend(t.args)


def _body_goals(clause: object) -> Iterator[tuple[Term, bool]]:
    """(term, is_closure) for every term in goal position in a clause's body (directives are
    clauses with a body); a closure is a goal that a meta-call extends with arguments."""
    if isinstance(clause, (Clause, AnnotatedDisjunction)):
        stack: list[tuple[object, bool]] = [(clause.body, False)]
    elif isinstance(clause, Term) and clause.functor == ":-" and clause.arity == 1:
        stack = [(clause.args[0], False)]
    else:
        return
    while stack:
        goal, closure = stack.pop()
        if not isinstance(goal, Term) or isinstance(goal, (Var, Constant)):
            continue
        yield goal, closure
        if closure:
            continue
        goals, closures = _GOAL_ARGS.get((str(goal.functor), goal.arity), ((), ()))
        inner = [(i, False) for i in goals] + [(i, True) for i in closures]
        stack.extend((goal.args[i], c) for i, c in sorted(inner, reverse=True))  # left first


def check_untrusted(clauses: list[object], defined: set[tuple[str, int]],
                    fail: Callable[[str, object, object], None]) -> None:
    """Call ``fail(message, term, clause)`` for the first refused built-in (it raises)."""
    for clause in clauses:
        for term, reason in refused_goals(clause):
            if reason.endswith("|standard"):
                if any(name == str(term.functor) for name, _ in defined):
                    continue  # the pack's own predicate of that name: data
                reason = reason[:-len("|standard")]
            fail(reason, term, clause)


# ------------------------------------------------------------------ run-time engines
def _resource_transparent_try_call(term, *args, **kwdargs):
    """try_call/N as ProbLog has it, except that MemoryError and RecursionError propagate."""
    try:
        return _builtin_call(term, args, **kwdargs)
    except (MemoryError, RecursionError):
        raise
    except Exception:  # noqa: BLE001 - try_call's meaning: an error is a failure
        return True, kwdargs["callback"].notifyComplete()


class BoundedEngine(DefaultEngine):
    """ProbLog's engine with try_call/N transparent to resource errors, and a hook that runs
    when grounding is done (the worker reports it, so a timeout can say which phase hit it)."""

    def __init__(self, on_grounded: Callable[[], None] | None = None, **kwdargs):
        self.on_grounded = on_grounded
        super().__init__(**kwdargs)

    def load_builtins(self):
        super().load_builtins()
        for n in range(1, 10):
            self.add_builtin("try_call", n, _resource_transparent_try_call)

    def ground_all(self, *args, **kwdargs):
        result = super().ground_all(*args, **kwdargs)
        if self.on_grounded is not None:
            self.on_grounded()
        return result


def _refuse(name: str, arity: int):
    def refuse(*_args, database=None, location=None, **_kw):
        line = database.lineno(location) if database is not None and location is not None else None
        raise RefusedBuiltin(_refusal(name, arity), line)
    return refuse


def _guard_use_module(original, position: int):
    """use_module that admits only an allowed library (its file name at ``position``)."""
    def use_module(*args, **kwdargs):
        if not allowed_library(args[position]):
            _refuse("use_module", 1)(**kwdargs)
        return original(*args, **kwdargs)
    return use_module


class UntrustedEngine(BoundedEngine):
    """The engine for untrusted packs: every refused built-in raises :class:`RefusedBuiltin`
    (whatever way the goal was built), ``use_module`` admits only :data:`ALLOWED_LIBRARIES`."""

    def load_builtins(self):
        super().load_builtins()
        registered = set(self.get_builtins())
        for name, arity in sorted(CODE_LOADING | PROBLOG_IO):
            if f"{name}/{arity}" in registered:
                self.add_builtin(name, arity, BooleanBuiltIn(_refuse(name, arity)))
        # use_module of an allowed library goes through (the scoped forms are what directives
        # compile to; the plain ones are reached by call/N)
        for name, arity, original, position in (
                ("_use_module", 2, _use_module, 1),  # (Scope, File)
                ("_use_module", 3, _builtin_use_module2_scope, 1),  # (Scope, File, Preds)
                ("use_module", 1, _builtin_use_module, 0),
                ("use_module", 2, _builtin_use_module2, 0)):
            self.add_builtin(name, arity, BooleanBuiltIn(_guard_use_module(original, position)))


def make_engine(trusted: bool, on_grounded: Callable[[], None] | None = None) -> DefaultEngine:
    """A fresh engine (engines carry state, e.g. ``unknown/1``): never shared between packs."""
    return (BoundedEngine if trusted else UntrustedEngine)(on_grounded=on_grounded)
