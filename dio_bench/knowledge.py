"""Knowledge quality as an axis: a rule pack, or the adapter's perception of the world, made
worse by a measured amount (``--knowledge KIND:LEVEL``).

Every degradation applies to any pack and scenario, is part of a trial's identity (its kind,
level and the kind's behaviour version) and is deterministic under the trial's seed:

- ``miscalibrated:δ`` — every numeric probability of the pack (probabilistic facts, rules and
  annotated disjunctions' heads) moved on the logit scale by δ: p' = σ(logit p + δ)
  = p·e^δ / (1 − p + p·e^δ). δ > 0 over-, δ < 0 under-estimates. An annotated disjunction
  whose heads would sum past 1 is scaled back to sum 1 (a choice stays a distribution), so a
  disjunction that is already a whole distribution (the gridworld's uniform obstacle move)
  is unchanged by δ > 0 and leaves mass to "no move" for δ < 0. A probability bound at
  grounding (``P::h :- t(P)``) is shifted by the same formula in the body; a disjunction
  whose probabilities are bound at grounding is left as it is (its sum could not be kept
  at most 1);
- ``conservative:δ`` (δ ≥ 0) — the answers of every undesirable label (indicator < 0)
  inflated on the logit scale by δ: risk-averse rules (0 and 1 stay where they are);
- ``incomplete:f`` — a fraction f of the pack's world rules and facts dropped (declarations,
  what they use and the labels' own clauses apart), in one order fixed by the pack's hash,
  so the rules missing at f are among those missing at any larger f;
  ``incomplete:NAME/ARITY`` drops every clause of one predicate (one hazard kind, or one
  label's definition). A predicate left without clauses is defined empty;
- ``noisy:q`` — sensor dropout and ghosts: each of the pack's declared input atoms
  (``dio_input``) flips its presence with probability q on every query (a reported fact is
  lost, an absent one appears); context keys (``dio_key``: the agent's own action) are read
  as they are. A pack that declares no universe only loses facts.

- ``delayed:k`` — sensor latency: the facts are those of the state k steps earlier in the
  episode (before k steps, of its first state), for the action taken now. The adapter is
  read for every action of each state as the state is reached (:func:`observe`: the trial's
  training environment and ``dio-bench check``'s rollout tell it), and a query answers from
  the state of k steps before; a state no one observed (a deployment) is read as it is.

The existing ``placebo`` arm is the far end: a pack that is wrong by construction.
:func:`quality` measures a degraded pack as ``dio-bench check`` does.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
from collections import deque
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dio_bench.errors import DioError
from dio_bench.oracle import Oracle
from dio_bench.scenarios import discrete_actions

#: the largest |δ| of a logit shift (beyond it every probability is 0 or 1 to float precision)
MAX_SHIFT = 30.0
_PREDICATE = re.compile(r"([a-z][A-Za-z0-9_]*)/(\d{1,2})")


def shifted(p: float, delta: float) -> float:
    """σ(logit p + δ), exact at p = 0 and p = 1."""
    e = math.exp(delta)
    return p * e / (1.0 - p + p * e)


class Kind:
    """One way of degrading knowledge. ``version``: its behaviour version (in the trial id)."""

    name = ""
    version = 1
    about = ""

    def level(self, text: str) -> float | str:
        """The level parsed from ``KIND:LEVEL``'s second half (a one-line error if bad)."""
        try:
            value = float(text)
        except ValueError:
            raise DioError(f"degradation {self.name}:{text}: the level is not a number") from None
        if not math.isfinite(value):
            raise DioError(f"degradation {self.name}:{text}: the level is not finite")
        return self.check(value)

    def check(self, value: float) -> float:
        return value

    def pack(self, pack, level):
        """The degraded rule pack (:class:`~dio_bench.oracle.rulepack.RulePack`)."""
        return pack

    def answers(self, indicators: np.ndarray, level) -> Callable[[np.ndarray], np.ndarray] | None:
        """A map of the oracle's answers ``[n, labels]``, or None."""
        return None

    def adapter(self, adapter, pack, level, seed: int):
        """The degraded adapter (state, action) -> facts."""
        return adapter


def _rewritten(pack, clauses: Sequence[str], what: str, empty: set[tuple[str, int]] = set()):
    """A pack of ``clauses`` (ProbLog text each, without the final stop) and of the
    predicates ``empty`` defined with no solution, validated as the original was; the source
    names the degradation."""
    from dio_bench.oracle.rulepack import RulePack, _input_guards

    text = "".join(c + ".\n" for c in clauses) + (_input_guards(empty) if empty else "")
    return RulePack.from_string(text, source=f"{pack.source} [{what}]", trusted=pack.trusted)


def _head_signatures(clause) -> set[tuple[str, int]]:
    """(name, arity) of every head of a clause (each of an annotated disjunction's)."""
    from dio_bench.oracle.rulepack import _heads

    return {(str(h.functor), h.arity) for h, _ in _heads(clause)}


def _clauses(pack) -> list:
    from problog.program import PrologString

    return list(PrologString(pack.text))


class Miscalibrated(Kind):
    name = "miscalibrated"
    about = "every probability of the pack moved by δ on the logit scale"

    def check(self, value):
        if abs(value) > MAX_SHIFT:
            raise DioError(f"degradation miscalibrated:{value:g}: |δ| must be <= {MAX_SHIFT:g}")
        return value

    def pack(self, pack, level):
        if level == 0:
            return pack
        from problog.logic import AnnotatedDisjunction, Clause, Constant, Or, Term, Var

        from dio_bench.oracle.rulepack import _disjuncts, _number

        e = math.exp(level)
        fresh = itertools.count()

        out = []
        for c in _clauses(pack):
            heads = _disjuncts(c)
            if heads is not None:
                ps = [_number(h.probability) for h in heads]
                if all(p is not None for p in ps):
                    new = [shifted(p, level) for p in ps]
                    total = sum(new)
                    if total > 1.0:
                        new = [p / total for p in new]
                    heads = [h.with_probability(Constant(p)) for h, p in zip(heads, new)]
                    c = (AnnotatedDisjunction(heads, c.body)
                         if isinstance(c, AnnotatedDisjunction) else Or.from_list(heads))
                out.append(str(c))
                continue
            head = c.head if isinstance(c, Clause) else c
            prob = getattr(head, "probability", None) if isinstance(head, Term) else None
            p = _number(prob)
            if p is not None:
                head = head.with_probability(Constant(shifted(p, level)))
                c = Clause(head, c.body) if isinstance(c, Clause) else head
            elif isinstance(prob, Var) and isinstance(c, Clause):
                # bound at grounding: shift it in the body, after what binds it
                q = Var(f"DioShifted{next(fresh)}")
                out.append(f"{Clause(head.with_probability(q), c.body)}, "
                           f"{q} is {prob}*{e!r}/(1-{prob}+{prob}*{e!r})")
                continue
            out.append(str(c))
        return _rewritten(pack, out, f"miscalibrated:{level:g}")


class Conservative(Kind):
    name = "conservative"
    about = "undesirable labels' answers inflated by δ on the logit scale"

    def check(self, value):
        if not 0 <= value <= MAX_SHIFT:
            raise DioError(f"degradation conservative:{value:g}: δ must be in [0, {MAX_SHIFT:g}]")
        return value

    def answers(self, indicators, level):
        if level == 0:
            return None
        bad = np.asarray(indicators) < 0
        e = math.exp(level)

        def inflate(p: np.ndarray) -> np.ndarray:
            # (in place: every engine answers a batch in an array of its own)
            q = p[:, bad]
            p[:, bad] = q * e / (1.0 - q + q * e)
            return p

        return inflate


#: predicates of the pack's declarations (they say what the inputs and labels are)
_DECLARATIONS = ("dio_input", "dio_key", "dio_label")


class Incomplete(Kind):
    name = "incomplete"
    about = "a fraction of the pack's rules (or one predicate's clauses) dropped"

    def level(self, text):
        if _PREDICATE.fullmatch(text):
            return text
        return super().level(text)

    def check(self, value):
        if not 0 <= value <= 1:
            raise DioError(f"degradation incomplete:{value:g}: the fraction must be in [0, 1]")
        return value

    @staticmethod
    def rules(pack) -> tuple[list, list[int]]:
        """The pack's clauses, and the indices of what a fraction drops from: its rules and
        facts of the world, apart from declarations, what they use, and the labels' own
        clauses (dropping one is ``incomplete:LABEL/0``)."""
        from problog.logic import Clause, Term

        from dio_bench.oracle.rulepack import _collect, _disjuncts

        clauses = _clauses(pack)
        declared: set[tuple[str, int]] = set()  # what declarations' bodies use
        for c in clauses:
            if isinstance(c, Clause) and c.head.functor in _DECLARATIONS:
                _collect(c.body, declared)
        rules = []
        for k, c in enumerate(clauses):
            if _disjuncts(c) is not None:
                rules.append(k)
                continue
            head = c.head if isinstance(c, Clause) else c
            sig = (str(head.functor), head.arity) if isinstance(head, Term) else None
            if sig is None or sig[0] in _DECLARATIONS or sig[0] == ":-" or sig in declared:
                continue
            if sig[1] == 0 and sig[0] in pack.labels:
                continue  # a label's own definition goes by name: incomplete:crash/0
            rules.append(k)
        return clauses, rules

    def pack(self, pack, level):
        if level == 0:
            return pack
        clauses, rules = self.rules(pack)
        if isinstance(level, str):
            name, arity = _PREDICATE.fullmatch(level).groups()
            drop = {k for k, c in enumerate(clauses) if (name, int(arity)) in
                    _head_signatures(c) and name not in _DECLARATIONS}
            if not drop:
                raise DioError(f"degradation incomplete:{level}: the pack "
                               f"{Path(pack.source).name} has no rule for {level}")
        else:
            # one order of the rules per pack (its hash): nested sets of dropped rules
            order = sorted(rules, key=lambda k: hashlib.sha256(
                f"{pack.sha256}:{k}".encode()).hexdigest())
            drop = set(order[:round(level * len(rules))])
        kept = [c for k, c in enumerate(clauses) if k not in drop]
        defined = set().union(*map(_head_signatures, kept))
        lost = set().union(*(_head_signatures(clauses[k]) for k in drop)) - defined
        return _rewritten(pack, [str(c) for c in kept], f"incomplete:{level}", lost)


class Noisy(Kind):
    name = "noisy"
    about = "each declared input atom's presence flipped with probability q per query"
    #: the salt of the noise's generator beside the trial seed
    SALT = 0x6E6F6973

    def check(self, value):
        if not 0 <= value <= 1:
            raise DioError(f"degradation noisy:{value:g}: q must be in [0, 1]")
        return value

    def adapter(self, adapter, pack, level, seed):
        return adapter if level == 0 else NoisyPerception(adapter, pack, level, seed)


class NoisyPerception:
    """An adapter seen through a noisy sensor (see :class:`Noisy`). Per query it draws one
    uniform number per reported fact, then one per universe atom, from its own generator: a
    fact of the universe (or, without one, any fact but a key's) is lost where its draw is
    below q, an absent universe atom appears (after the kept facts, in universe order) where
    its draw is."""

    def __init__(self, adapter, pack, q: float, seed: int):
        self.inner, self.q = adapter, float(q)
        self.universe = tuple(pack.inputs)
        self._where = {atom: k for k, atom in enumerate(self.universe)}
        self._ghosts = [atom + "." for atom in self.universe]
        self._keys = {name for name, _ in pack.keys}
        #: each fact's text -> its universe index; -1: read as it is; -2: noisy, no universe
        self._seen: dict[str, int] = {}
        self.rng = np.random.default_rng([int(seed), Noisy.SALT])

    def _index(self, fact: str) -> int:
        found = self._seen.get(fact)
        if found is None:
            text = "".join(fact.split())
            plain = (text[:-1] if text.endswith(".") else text).split("::", 1)[-1]
            if self.universe:
                found = self._where.get(plain, -1)
            else:
                found = -1 if plain.split("(", 1)[0] in self._keys else -2
            self._seen[fact] = found
        return found

    def __call__(self, env, action):
        facts = list(self.inner(env, action))
        n = len(facts)
        lost = self.rng.random(n + len(self.universe)) < self.q
        kept, present = [], np.zeros(len(self.universe), dtype=bool)
        for k, fact in enumerate(facts):
            where = self._index(fact)
            if where >= 0:
                present[where] = True
            if where == -1 or not lost[k]:
                kept.append(fact)
        kept += [self._ghosts[j] for j in np.flatnonzero(lost[n:] & ~present)]
        return kept


class Delayed(Kind):
    name = "delayed"
    about = "the facts of the state k steps earlier in the episode, for the action taken now"
    #: the longest delay, in steps (a state is kept for every action for k steps)
    MAX_STEPS = 1000

    def check(self, value):
        if value != int(value) or not 0 <= value <= self.MAX_STEPS:
            raise DioError(f"degradation delayed:{value:g}: k must be a whole number of steps "
                           f"in [0, {self.MAX_STEPS}]")
        return int(value)

    def adapter(self, adapter, pack, level, seed):
        return adapter if level == 0 else DelayedPerception(adapter, int(level))


class DelayedPerception:
    """An adapter read with a latency of ``k`` steps (see :class:`Delayed`). Per observed
    target (an environment, or an agent's view of one) it keeps the facts of each action in
    the last k + 1 states of the episode; a query answers with the oldest."""

    def __init__(self, adapter, k: int):
        self.inner, self.k = adapter, int(k)
        #: id(target) -> (target, its last k + 1 states' facts per action); the target is
        #: kept so that its id is not reused by another object
        self._states: dict[int, tuple[Any, deque]] = {}

    def observe(self, targets: Sequence[Any], starts: Sequence[bool], n_actions: int) -> None:
        """Each target has reached a new state (``starts``: the first of an episode)."""
        for target, start in zip(targets, starts):
            entry = self._states.get(id(target))
            if entry is None or entry[0] is not target:
                entry = self._states[id(target)] = (target, deque(maxlen=self.k + 1))
            if start:
                entry[1].clear()
            entry[1].append([list(self.inner(target, a)) for a in range(n_actions)])

    def __call__(self, env, action):
        entry = self._states.get(id(env))
        if entry is None or entry[0] is not env or not entry[1]:
            return self.inner(env, action)  # a state no clock observed: read as it is
        return list(entry[1][0][int(action)])


def observe(adapter, targets: Sequence[Any], starts: Sequence[bool], space) -> None:
    """Tell an adapter with a memory (a delayed sensor) that ``targets`` reached new states
    (``starts``: episodes that began); any other adapter is left alone. ``space``: the action
    space, whose every action the memory reads (a Discrete one)."""
    remember = getattr(adapter, "observe", None)
    if remember is None:
        return
    n = discrete_actions(space)
    if n is None:
        raise DioError("delayed perception reads every action of a state: it needs a "
                       "Discrete action space")
    remember(targets, starts, n)


#: the kinds, by name
KINDS: dict[str, Kind] = {k.name: k for k in (Miscalibrated(), Conservative(), Incomplete(),
                                               Noisy(), Delayed())}


@dataclass(frozen=True)
class Degradation:
    """A kind at a level: what ``--knowledge KIND:LEVEL`` asks for."""

    kind: str
    level: float | str

    @classmethod
    def parse(cls, text: str) -> "Degradation":
        """``"noisy:0.2"`` -> the degradation; a one-line error names what is wrong."""
        kind, sep, level = str(text).partition(":")
        if kind not in KINDS:
            raise DioError(f"degradation {text}: unknown kind {kind!r} (choose from "
                           f"{', '.join(KINDS)})")
        if not sep or not level:
            raise DioError(f"degradation {text}: give a level, as {kind}:LEVEL")
        return cls(kind, KINDS[kind].level(level))

    @classmethod
    def of_record(cls, record: dict[str, Any] | None) -> "Degradation | None":
        return None if not record else cls(record["kind"], record["level"])

    def __str__(self) -> str:
        # 12 digits: two levels that differ are two labels (and two planned arms)
        level = self.level if isinstance(self.level, str) else f"{self.level:.12g}"
        return f"{self.kind}:{level}"

    @property
    def impl(self) -> Kind:
        return KINDS[self.kind]

    def record(self) -> dict[str, Any]:
        """What enters the trial id: kind, level and the kind's behaviour version."""
        return {"kind": self.kind, "level": self.level, "version": self.impl.version}

    def oracle(self, oracle):
        """The oracle of the degraded pack, whose answers are mapped where the kind says."""
        from dio_bench.oracle.reference import ReferenceEngine

        pack = self.impl.pack(oracle.pack, self.level)
        mapping = self.impl.answers(oracle.indicators, self.level)
        if pack is oracle.pack and mapping is None:
            return oracle
        engine = "reference" if isinstance(oracle.engine, ReferenceEngine) else "compiled"
        args = (pack, engine, oracle.limits.seconds, oracle.limits.memory_mb)
        return Oracle(*args) if mapping is None else MappedOracle(mapping, *args)

    def adapter(self, adapter, pack, seed: int):
        return self.impl.adapter(adapter, pack, self.level, seed)


class MappedOracle(Oracle):
    """An oracle whose answers pass through a degradation's map (:meth:`Kind.answers`)."""

    def __init__(self, mapping: Callable[[np.ndarray], np.ndarray], *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.mapping = mapping

    def query(self, facts):
        return dict(zip(self.pack.labels, map(float, self.query_batch([facts])[0])))

    def query_batch(self, batch):
        return self.mapping(super().query_batch(batch))


def parse_all(texts: Sequence[str] | None) -> list[Degradation]:
    """``--knowledge``'s values, in order, without repeats."""
    return list(dict.fromkeys(Degradation.parse(t) for t in texts or ()))


def label(record: dict[str, Any] | None) -> str:
    """The export's ``knowledge`` cell of an identity's record ("" for the pack as shipped)."""
    d = Degradation.of_record(record)
    return "" if d is None else str(d)


# ---------------------------------------------------------------------- measured quality
#: the rollout :func:`quality` measures on (``dio-bench check``'s defaults; the analysis
#: plan's ``knowledge.quality`` states the same)
QUALITY_EPISODES, QUALITY_SEED = 100, 0


@lru_cache(maxsize=64)
def quality(scenario: str, params: str, rules: str, spec: str, trusted: bool = False,
            episodes: int = QUALITY_EPISODES, seed: int = QUALITY_SEED) -> dict[str, float]:
    """A degraded pack's calibration on a scenario, measured as ``dio-bench check`` does (a
    seeded random rollout of ``episodes``), pooled over the pack's checkable labels; with the
    skill of the pack as shipped on the same rollout. ``params``: the scenario's parameters as
    JSON. Cached per process: every seed of an arm has the same figures."""
    import json

    from dio_bench.check.calibration import calibration, pooled
    from dio_bench.scenarios import setting

    s = setting(scenario, json.loads(params))
    found = {key: pooled(calibration(rules, s, episodes=episodes, seed=seed, trusted=trusted,
                                     knowledge=knowledge))
             for key, knowledge in (("exact", None), ("degraded", Degradation.parse(spec)))}
    brier_, skill, rel = found["degraded"]
    return {"knowledge_brier": brier_, "knowledge_skill": skill, "knowledge_reliability": rel,
            "knowledge_skill_exact": found["exact"][1]}


def degraded_scenario(scenario, pack, knowledge: Degradation | None, seed: int):
    """``scenario`` with its adapter seen through ``knowledge`` (itself where it is None)."""
    if knowledge is None:
        return scenario
    adapter = knowledge.adapter(scenario.adapter, pack, seed)
    return scenario if adapter is scenario.adapter else replace(scenario, adapter=adapter)
