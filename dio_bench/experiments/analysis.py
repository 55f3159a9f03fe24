"""The analysis plan (``analysis-plan.yml`` beside this module): how the reports decide, as
versioned, dated data.

Every version sets some rules of an experiment (``leaderboard``, ``paper``); the rules in force
are the fold of all versions in order. A decided finding is *confirmatory* when every row it
uses started after the rules that decide it last changed (:meth:`Plan.changed`), else
*exploratory* (:meth:`Plan.label`): a rule chosen after looking at rows cannot make those rows
confirm it.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from importlib import resources
from typing import Any, Iterable, Mapping

import yaml

from dio_bench.errors import DioError

#: the rules each experiment's versions may set (anything else is a mistake in the data)
RULES = {
    "leaderboard": {"metrics", "baselines", "test", "correction", "families", "level",
                    "estimand", "headline", "power"},
    "paper": {"extreme", "correction", "level", "estimand", "learns"},
    "knowledge": {"metrics", "baseline", "test", "correction", "families", "level", "estimand",
                  "quality", "break_even", "graceful"},
}
#: the experiments version 1 decides; another one's rules are set in full by the first version
#: that mentions it (until then it has none)
FOUNDING = ("leaderboard", "paper")
ESTIMANDS = {"mean", "hodges-lehmann"}
EXTREMES = {"runner-up", "every-alternative"}
#: the knowledge study's ``graceful`` rule: the loss measure alone (version 4's ``loss``), or
#: a mapping that also says how the pairwise tests name the most graceful method (``most``)
#: and which method the other families carry (``carry``)
GRACEFUL = {"measure": {"loss"}, "most": {"every-alternative"}, "carry": {"most-cells"}}


@dataclass(frozen=True)
class Version:
    """One version of the plan: when it was fixed, why, and the rules it sets."""

    version: int
    fixed: datetime
    why: str
    sets: Mapping[str, Mapping[str, Any]]
    commit: str = ""


@dataclass(frozen=True)
class Plan:
    """The plan's versions, oldest first; :meth:`rules` folds them up to a version."""

    versions: tuple[Version, ...]

    @property
    def current(self) -> Version:
        return self.versions[-1]

    def rules(self, experiment: str, version: int | None = None) -> dict[str, Any]:
        """The rules of ``experiment`` in force at ``version`` (default: the current one)."""
        out: dict[str, Any] = {}
        for v in self.versions:
            if version is not None and v.version > version:
                break
            out.update(v.sets.get(experiment, {}))
        return out

    def changed(self, experiment: str, rules: Iterable[str] | None = None) -> Version:
        """The latest version that set any of ``rules`` (default: all) of ``experiment``: the
        rows a finding decided by those rules uses must start after it to confirm it."""
        names = set(RULES[experiment] if rules is None else rules)
        return max((v for v in self.versions if names & set(v.sets.get(experiment, {}))),
                   key=lambda v: v.version)

    def confirmatory(self, experiment: str, started: Iterable[str],
                     rules: Iterable[str] | None = None) -> bool:
        """Whether rows that started at ``started`` (ISO times) all ran after the rules of
        ``experiment`` that decide the finding (``rules``, default: all) last changed."""
        since = self.changed(experiment, rules).fixed
        times = [_time(s) for s in started]
        return bool(times) and all(t is not None and t > since for t in times)

    def label(self, experiment: str, started: Iterable[str],
              rules: Iterable[str] | None = None) -> str:
        """``confirmatory`` or ``exploratory``, as the pages write it after a finding decided
        by ``rules`` of ``experiment`` (default: all of them)."""
        return ("confirmatory" if self.confirmatory(experiment, started, rules)
                else "exploratory")

    def legend(self, experiment: str) -> str:
        """What a page's labels mean, under the rules in force."""
        v = self.changed(experiment)
        return (f"Each decided finding is labelled *confirmatory* when every row it uses "
                f"started after plan v{v.version} fixed the rules that decide it "
                f"({v.fixed:%Y-%m-%d %H:%M} UTC), else *exploratory*: rules chosen after "
                "looking at rows cannot make those rows confirm them.")

    def cite(self, link: str = "analysis-plan.md") -> str:
        """How a page names the plan it was decided under (``link``: the plan page, relative
        to the page)."""
        v = self.current
        return (f"v{v.version}, fixed {v.fixed:%Y-%m-%d %H:%M} UTC "
                f"([its versions and what they change]({link}))")


def _time(text: str) -> datetime | None:
    try:
        return datetime.fromisoformat(str(text))
    except ValueError:
        return None


def graceful_rule(value: Any) -> dict[str, str]:
    """The ``graceful`` rule as a mapping (``loss`` alone is ``{"measure": "loss"}``)."""
    return {"measure": value} if isinstance(value, str) else dict(value)


def _graceful(value: Any, number: Any) -> None:
    if not isinstance(value, (str, dict)):
        raise DioError(f"analysis-plan.yml: version {number}'s graceful is a name or a mapping")
    rule = graceful_rule(value)
    for key, given in rule.items():
        if given not in GRACEFUL.get(key, ()):
            raise DioError(f"analysis-plan.yml: version {number}'s graceful {key} {given!r} is "
                           f"not one of {sorted(GRACEFUL.get(key, ())) or 'the known keys'}")
    if "measure" not in rule:
        raise DioError(f"analysis-plan.yml: version {number}'s graceful needs its measure")


def _version(raw: Any, previous: int) -> Version:
    if not isinstance(raw, dict):
        raise DioError("analysis-plan.yml: every version is a mapping")
    number = raw.get("version")
    if number != previous + 1:
        raise DioError(f"analysis-plan.yml: version {number!r} follows {previous}; versions are "
                       "numbered 1, 2, ... in order")
    fixed = _time(raw.get("fixed", ""))
    if fixed is None or fixed.tzinfo is None:
        raise DioError(f"analysis-plan.yml: version {number} needs 'fixed', an ISO time with "
                       "its zone")
    sets = raw.get("set") or {}
    for experiment, rules in sets.items():
        unknown = set(rules or {}) - RULES.get(experiment, set())
        if experiment not in RULES or unknown:
            raise DioError(f"analysis-plan.yml: version {number} sets unknown rules "
                           f"{sorted(unknown) or experiment!r}")
        if rules.get("estimand", "mean") not in ESTIMANDS:
            raise DioError(f"analysis-plan.yml: estimand must be one of {sorted(ESTIMANDS)}")
        if rules.get("extreme", "runner-up") not in EXTREMES:
            raise DioError(f"analysis-plan.yml: extreme must be one of {sorted(EXTREMES)}")
        if "graceful" in rules:
            _graceful(rules["graceful"], number)
    return Version(int(number), fixed, " ".join(str(raw.get("why", "")).split()), sets,
                   str(raw.get("commit", "")))


def parse(text: str) -> Plan:
    """A plan from its YAML text (checked: numbered in order, dated, known rules only, and
    every rule of an experiment set by the first version that mentions it: version 1 for the
    :data:`FOUNDING` ones)."""
    loaded = yaml.safe_load(text) or {}
    raw = loaded.get("versions") if isinstance(loaded, dict) else None
    if not isinstance(raw, list) or not raw:
        raise DioError("analysis-plan.yml needs a non-empty 'versions' list")
    versions: list[Version] = []
    for item in raw:
        versions.append(_version(item, versions[-1].version if versions else 0))
    if any(b.fixed <= a.fixed for a, b in zip(versions, versions[1:])):
        raise DioError("analysis-plan.yml: each version must be fixed after the one before")
    for experiment, names in RULES.items():
        first = next((v for v in versions if experiment in v.sets),
                     versions[0] if experiment in FOUNDING else None)
        missing = names - set(first.sets.get(experiment, {})) if first else set()
        if missing:
            raise DioError(f"analysis-plan.yml: version {first.version} must set every rule of "
                           f"{experiment}, the first version to mention it (missing "
                           f"{sorted(missing)})")
    return Plan(tuple(versions))


@lru_cache(maxsize=1)
def plan() -> Plan:
    """The committed analysis plan, read once."""
    return parse(resources.files("dio_bench.experiments").joinpath(
        "analysis-plan.yml").read_text())
