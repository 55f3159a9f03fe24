"""Methods: how a trial uses the rules. One small class per method, one registry.

- ``none``: no shaping (the baseline; any method at alpha = 0 is this arm);
- ``dio``: the paper's translation unit with the scenario's rule pack (or ``--rules``);
- ``penalty`` (control): the label's *realised* indicator instead of its probability — the
  same expected shaping, without the knowledge;
- ``placebo`` (control): DIO's shaping from the scenario's deliberately wrong rule pack.

A method says which rule pack it reads (:meth:`Method.rules`) and wraps the vectorised
environment (:meth:`Method.wrap`). Adding one is a class here and its test.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

from dio_bench.errors import DioError
from dio_bench.scenarios import Scenario


class Method(ABC):
    """Base: what a method needs from the rules, and how it changes the reward."""

    name = ""
    #: does it query the oracle during training (then the compiled engine is loaded)?
    queries_oracle = False

    def rules(self, scenario: Scenario, override: Path | None) -> Path | None:
        """The rule pack this method reads (its content hash enters the trial id)."""
        return override or scenario.rules

    @abstractmethod
    def wrap(self, venv, scenario: Scenario, rules: Path | None, alpha: float,
             trusted: bool = False):
        """The training VecEnv: ``venv`` with this method's reward (and action) changes."""


class NoShaping(Method):
    name = "none"

    def rules(self, scenario, override):
        return None

    def wrap(self, venv, scenario, rules, alpha, trusted=False):
        from dio_bench.shaping import VecRealisedPenalty

        # alpha 0 of the penalty wrapper: no shaping, but info carries r_rl like every arm's
        return VecRealisedPenalty(venv, {}, {}, 0.0, scenario.S)


class DIO(Method):
    name = "dio"
    queries_oracle = True

    def wrap(self, venv, scenario, rules, alpha, trusted=False):
        from dio_bench.oracle import Oracle
        from dio_bench.shaping import VecDIOReward

        oracle = Oracle.from_file(rules, **({"trusted": True} if trusted else {}))
        return VecDIOReward(venv, oracle, scenario.adapter, alpha, scenario.S)


class Penalty(Method):
    name = "penalty"

    def wrap(self, venv, scenario, rules, alpha, trusted=False):
        from dio_bench.oracle.rulepack import RulePack
        from dio_bench.shaping import VecRealisedPenalty

        pack = RulePack.from_file(rules, **({"trusted": True} if trusted else {}))
        return VecRealisedPenalty(venv, dict(pack.labels), dict(scenario.realised), alpha,
                                  scenario.S)


class Placebo(DIO):
    name = "placebo"

    def rules(self, scenario, override):
        if scenario.placebo_rules is None:
            raise DioError(f"scenario {scenario.name!r} ships no placebo rule pack")
        return scenario.placebo_rules


METHODS: dict[str, Method] = {m.name: m for m in (NoShaping(), DIO(), Penalty(), Placebo())}


def get(name: str) -> Method:
    if name not in METHODS:
        raise DioError(f"unknown method {name!r} (choose from {', '.join(METHODS)})")
    return METHODS[name]


def describe() -> dict[str, Any]:
    return {name: (type(m).__doc__ or "").strip() for name, m in METHODS.items()}
