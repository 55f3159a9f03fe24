"""Display names of scenario settings in tables and exports."""

from __future__ import annotations

from typing import Any

from dio_bench.scenarios import registry


def display_name(scenario: str, params: dict[str, Any]) -> str:
    """The registered scenario name, or family-<density> for a re-densitied one."""
    s = registry().get(scenario)
    if s is None:
        return scenario
    for other in registry().values():  # e.g. gridworld at density 0.2 is gridworld-dense
        if other.family == s.family and dict(other.params) == dict(params):
            return other.name
    return f"{s.family}-{s.density_param}{params.get(s.density_param)}"
