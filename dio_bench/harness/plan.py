"""From planned cells to trials: a :class:`Cell` is a seed of an arm as an experiment plans it;
:func:`specify` gives it its identity (:class:`~dio_bench.harness.spec.TrialSpec`): the rule
pack's hash and what the method reads of it, the validated hyperparameters, the versions of the
libraries installed here.

The expansion of a command line or of an experiment into cells is the experiments layer's
(:mod:`dio_bench.experiments`); this module knows nothing of budgets' names or seed counts.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

from dio_bench import algorithms, plugins
from dio_bench import methods as _methods
from dio_bench.errors import DioError
from dio_bench.export import compact
from dio_bench.harness.spec import TrialSpec, library_versions
from dio_bench.knowledge import Degradation
from dio_bench.names import display_name
from dio_bench.oracle.rulepack import RulePack
from dio_bench.scenarios import Scenario


@dataclass(frozen=True)
class Cell:
    """One planned trial before its identity is resolved: a seed of one arm on one setting.

    Everything here is data (the scenario's parameters, the tables, the experiment): two cells
    are the same planned trial whatever is installed. :meth:`key` is what an export row must
    hold to be this cell (:func:`row_key`): the report counts a cell done by it, without
    hashing anything installed.
    """

    scenario: Scenario
    method: str
    algo: str
    hyperparams: dict[str, Any]
    alpha: float
    seed: int
    budget: str
    frames: int
    deploy_episodes: int
    #: the rule pack the method reads (None for ``none``)
    rules: Path | None = None
    tau: float | None = None
    #: the degradation of the knowledge the method reads, as ``KIND:LEVEL`` ("" for none)
    knowledge: str = ""

    @property
    def name(self) -> str:
        return display_name(self.scenario.name, dict(self.scenario.params))

    @property
    def family(self) -> str:
        return self.scenario.family

    def key(self) -> tuple:
        return cell_key(self.name, self.algo, compact(self.hyperparams), self.method,
                        self.rules.name if self.rules is not None else "", self.alpha,
                        self.tau, self.seed, self.frames, self.deploy_episodes, self.knowledge)


def _num(value: Any) -> str:
    """A weight as the export writes it (6 significant digits), "" for a gap."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return ""
    return "" if v != v else f"{v:.6g}"


def cell_key(name: str, algo: str, hyperparams: str, method: str, rules: str, alpha: Any,
             tau: Any, seed: Any, frames: Any, deploy_episodes: Any,
             knowledge: Any = "") -> tuple:
    """The key of a planned trial, built alike from a :class:`Cell` and an export row."""
    knowledge = "" if not isinstance(knowledge, str) else knowledge
    return (str(name), str(algo), str(hyperparams), str(method), str(rules or ""), _num(alpha),
            _num(tau), int(seed), int(frames), int(deploy_episodes), knowledge)


def row_key(row: Any) -> tuple:
    """The :meth:`Cell.key` of an export row (a mapping with the export's columns)."""
    return cell_key(row["name"], row["algo"], row["hyperparams"], row["method"], row["rules"],
                    row["alpha"], row["tau"], row["seed"], row["frames"], row["deploy_episodes"],
                    row.get("knowledge", ""))


def specify(cells: Sequence[Cell], *, engine: str = "compiled",
            trusted_rules: bool = False) -> list[TrialSpec]:
    """The trials of ``cells``, in their order. Every rule pack is read and validated and
    every algorithm's settings checked before anything trains."""
    packs: dict[Path, RulePack] = {}
    versions: dict[str, dict[str, str]] = {}
    degraded: set[tuple[Path | None, str]] = set()
    specs = []
    for c in cells:
        method = _methods.get(c.method)
        pack = None
        if c.rules is not None:
            if c.rules not in packs:
                packs[c.rules] = RulePack.from_file(
                    c.rules, **({"trusted": True} if trusted_rules else {}))
            pack = packs[c.rules]
        algorithms.validate(c.algo, c.hyperparams)
        knowledge = None
        if c.knowledge:
            if not method.queries_oracle:
                raise DioError(f"--knowledge {c.knowledge}: the {c.method} method reads no "
                               "probabilities of the rules, so there is nothing to degrade "
                               "(methods that do: " + ", ".join(
                                   n for n, m in _methods.registry().items() if m.queries_oracle)
                               + ")")
            knowledge = Degradation.parse(c.knowledge)
            if pack is not None and (c.rules, c.knowledge) not in degraded:
                knowledge.impl.pack(pack, knowledge.level)  # a level the pack refuses: now
                degraded.add((c.rules, c.knowledge))
        s = c.scenario
        if s.name not in versions:
            versions[s.name] = library_versions(s.libraries)
        specs.append(TrialSpec(
            scenario=s.name, family=s.family, params=dict(s.params), env_version=s.version,
            method=c.method, method_version=method.version, reads=method.reads(pack),
            algo=c.algo, hyperparams=dict(c.hyperparams), alpha=c.alpha, scale=s.S,
            seed=c.seed, budget=c.budget, frames=c.frames, deploy_episodes=c.deploy_episodes,
            rules=str(c.rules.resolve()) if c.rules is not None else None,
            rules_sha=pack.sha256 if pack is not None else "", versions=versions[s.name],
            tau=c.tau, trusted_rules=trusted_rules, engine=engine,
            method_plugin=plugins.identity(method, _methods.source(c.method)),
            learner_plugin=plugins.identity(algorithms.get(c.algo),
                                            algorithms.source(c.algo)),
            method_settings=method.settings(s) or None,
            knowledge=knowledge.record() if knowledge is not None else None))
        _storable(specs[-1])
    return specs


def _storable(spec: TrialSpec) -> None:
    """Refuse, before it trains, a trial whose record a store could not keep (a value that is
    not JSON, or not finite): otherwise it would train, fail to be stored, and train again on
    every rerun."""
    try:
        json.dumps(asdict(spec), allow_nan=False)
    except (TypeError, ValueError) as err:
        raise DioError(f"trial {spec.label()} cannot be recorded ({err}): refusing to train "
                       "it") from None
