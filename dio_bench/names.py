"""Display names of scenario settings in tables and exports."""

from __future__ import annotations

from typing import Any

from dio_bench.scenarios import registry

#: what an arm is, in export columns: a section (the setting, and the learner with its
#: settings at a budget) and, within it, the method, the rule pack it reads, its weight and
#: the degradation of its knowledge ("" for none: :mod:`dio_bench.knowledge`). The
#: leaderboards' pages and the nightly's comparisons group rows by the same key.
SECTION = ["name", "algo", "hyperparams", "budget", "frames"]
ARM = ["method", "rules", "alpha", "tau", "knowledge"]


def display_name(scenario: str, params: dict[str, Any]) -> str:
    """The registered scenario name, or family-<density> for a re-densitied one."""
    s = registry().get(scenario)
    if s is None:
        return scenario
    for other in registry().values():  # e.g. gridworld at density 0.2 is gridworld-dense
        if other.family == s.family and dict(other.params) == dict(params):
            return other.name
    return f"{s.family}-{s.density_param}{params.get(s.density_param)}"


def as_shipped(df):
    """The rows whose method read its knowledge as shipped (no ``--knowledge`` degradation):
    what every leaderboard and report compares. The degraded arms have a page of their own
    (:mod:`dio_bench.report.knowledge`). Rows from before the knowledge axis (no such column)
    are all as shipped, and get the column."""
    if "knowledge" not in df.columns:
        return df.assign(knowledge="")
    return df[df["knowledge"] == ""]
