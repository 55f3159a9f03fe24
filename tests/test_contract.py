"""The scenario contract, for every registered scenario (plugins' included).

Each scenario's environment passes gymnasium's ``check_env`` (PettingZoo's
``parallel_api_test`` for a multi-agent one), every episode of random rollouts ends in exactly
one valid outcome, the adapter's facts are plain ground facts inside the pack's declared
inputs and keys, the compiled engine equals the reference engine on visited states, and the
smoke budget holds a learning update of every algorithm (``dio_bench.check.contract``; the
same as ``dio-bench check --scenario S``).
"""

from __future__ import annotations

import pytest

from dio_bench.check import contract, format_contract
from dio_bench.scenarios import registry

CHECKS = {"rules", "api", "outcomes", "facts", "engines", "smoke[ppo]", "smoke[a2c]",
          "smoke[dqn]"}


@pytest.fixture(scope="module")
def circuits(tmp_path_factory):
    """One circuit cache for the module: the scenarios of a family share their pack, and a
    cached circuit is the same exact circuit (so no check depends on another's outcome)."""
    return tmp_path_factory.mktemp("contract-circuits")


@pytest.mark.parametrize("name", sorted(registry()))
def test_scenario_keeps_the_contract(name, circuits, monkeypatch):
    monkeypatch.setenv("DIO_BENCH_CACHE", str(circuits))
    results = contract(registry()[name])
    assert CHECKS <= {check for check, _, _ in results}
    failed = [check for check, ok, _ in results if not ok]
    assert not failed, format_contract(name, results)


def test_a_disk_cache_that_serves_nothing_fails_the_engines_check(tmp_path, monkeypatch):
    """The engines check reloads the circuits it compiled through a second engine: a cache that
    refuses its own entries (as it once refused every circuit with a constant above 1) fails."""
    from dio_bench.check.contract import _check_engines
    from dio_bench.check.rollout import rollout
    from dio_bench.oracle.compiled import DiskCache

    monkeypatch.setenv("DIO_BENCH_CACHE", str(tmp_path))
    scenario = registry()["gridworld-intermediate"]
    ro = rollout(scenario, episodes=2, steps=200, seed=0)
    ok, detail = _check_engines(scenario, ro, 4, 0)
    assert ok and "circuits served from the disk cache" in detail, detail
    monkeypatch.setattr(DiskCache, "load", lambda *args, **kwargs: None)
    monkeypatch.setenv("DIO_BENCH_CACHE", str(tmp_path / "fresh"))
    ok, detail = _check_engines(scenario, ro, 4, 0)
    assert not ok and "the disk cache did not serve them" in detail, detail
