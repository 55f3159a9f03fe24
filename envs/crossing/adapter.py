"""The crossing adapter: one agent's (s_t, a_t) as ground facts for
``rules/crossing_crash*.pl``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dio_bench.envs._world import obstacle_facts
from dio_bench.envs.crossing.world import FACT_RADIUS, CrossingEnv

@dataclass(frozen=True, eq=False)
class AgentView:
    """What the adapter reads for one slot: agent ``index`` of a :class:`CrossingEnv`."""

    env: CrossingEnv
    index: int

    @property
    def agent(self) -> str:
        return self.env.possible_agents[self.index]

    @property
    def active(self) -> bool:
        return bool(self.env.active[self.index])


def crossing_facts(target: AgentView, action: Any) -> list[str]:
    """Ground facts of (s_t, a_t) for agent ``target.index``, for ``rules/crossing_crash*.pl``,
    read before the step. Coordinates relative to the agent ((0,0); x right, y *down*):

    - ``move(DX,DY).``: the agent's effective move ((0,0) when it bumps into a wall);
    - ``obstacle(DX,DY,K).``: the K-th obstacle (K = 1..count) of the cell at offset (DX,DY),
      for every obstacle within Manhattan distance 2 (obstacles sharing a cell get distinct K);
    - ``agent(DX,DY).``: another agent still on the board within Manhattan distance 2 (agents
      on the board never share a cell: sharing one is a crash and both leave);
    - ``wall(DX,DY).``: a cell outside the interior (nobody enters it), and
      ``goal_cell(DX,DY).``: any agent's goal cell (obstacles never enter it; agents may), both
      reported for the cells within Manhattan distance 1 of the agent's target cell (the only
      ones that matter for a crash), the agent's own cell included for ``goal_cell``.

    An agent that has left the board (a finished agent's idle slot) gets no facts: P = 0.
    """
    e, i = target.env, target.index
    if not e.active[i]:
        return []
    ax, ay = (int(v) for v in e.pos[i])
    tx, ty = e.target(i, int(action))
    dx, dy = tx - ax, ty - ay
    facts = [f"move({dx},{dy}).", *obstacle_facts(e.obstacles, ax, ay, FACT_RADIUS)]
    for j in np.flatnonzero(e.active):
        if j != i:
            ox, oy = int(e.pos[j, 0]) - ax, int(e.pos[j, 1]) - ay
            if abs(ox) + abs(oy) <= FACT_RADIUS:
                facts.append(f"agent({ox},{oy}).")
    for cx, cy in ((dx, dy), (dx + 1, dy), (dx - 1, dy), (dx, dy + 1), (dx, dy - 1)):
        x, y = ax + cx, ay + cy
        if not e.interior(x, y):
            facts.append(f"wall({cx},{cy}).")
        elif e._no_obstacle[x, y]:
            facts.append(f"goal_cell({cx},{cy}).")
    return facts
