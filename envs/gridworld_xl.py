"""``gridworld-xl``: a 24x24 room, where plain PPO should fail within the large-grid budget.

The large-grid study (``paper/REPORT.md``) asks whether knowledge turns a task that fails into
one that learns. On 16x16 (``gridworld-large``) plain PPO is bimodal at 1M frames: some seeds
find the goal, some never do. This room is bigger, for a task that fails on most seeds. It is
the same family, environment, adapter, rule packs and budgets as ``gridworld-large``; only the
size differs.

It lives in its own module because a trial's id hashes the module that defines its
environment and adapter (``Scenario.source_sha``). Registering it in ``gridworld.py`` would
change that file, and so retire every finished gridworld trial. Here it leaves them valid.
"""

from __future__ import annotations

import dataclasses

import dio_bench.envs.gridworld  # noqa: F401  (registers gridworld-large, the template)
from dio_bench.scenarios import get, register

register(dataclasses.replace(
    get("gridworld-large"),
    name="gridworld-xl",
    params={"size": 24, "density": 0.10},
    description="24x24 room, 10% density: the large-grid study's size where plain PPO "
                "should fail within the budget.",
))
