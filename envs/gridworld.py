"""Dynamic obstacles in a gridworld: the paper's working example (section 5).

An agent walks an N x N room (walls included) from the top-left interior cell to a goal in the
bottom-right interior cell while ``n = round(density * (N-2)**2)`` obstacles wander about. Agent
and obstacles move *simultaneously*; each obstacle independently stays or steps up/down/left/right
with probability 1/5 each (a step into a wall or the goal cell stays put; obstacles may share
cells). The episode ends in exactly one outcome:

- ``success``: the agent enters the goal, reward +1 (terminated);
- ``failure``: a crash, i.e. the agent's new cell equals an obstacle's new cell, or agent and an
  obstacle swap cells, reward -1 (terminated);
- ``timeout``: the battery runs out after ``max_steps`` (default N**2) steps, reward -1 (truncated).

Every step, the last included, also costs -1/N**2 (the cost of living).

Coordinates follow minigrid: ``x`` grows to the right, ``y`` grows *downwards*. Actions are the
paper's absolute moves A_t = {0: right, 1: up, 2: down, 3: left}.

This module also holds the adapter (:func:`gridworld_facts`) that turns (s_t, a_t) into ground
ProbLog facts for ``rules/dynamic_obstacles*.pl``, and registers the ``gridworld-*`` scenarios
and the gymnasium id ``dio_bench/Gridworld-v0``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Ball, Goal
from minigrid.minigrid_env import MiniGridEnv

from dio_bench.costs import COST_LIMIT
from dio_bench.envs._world import (ACTION_DELTAS, OBSTACLE_DELTAS, VIEW, crashes, move_obstacles,
                                   no_obstacle_mask, obstacle_facts, padded_walls,
                                   sample_obstacles, window, window_counts)
from dio_bench.scenarios import (FAILURE, SUCCESS, TIMEOUT, Scenario, outcome_is, register,
                                 rule_pack)

__all__ = ["GridworldEnv", "gridworld_facts", "ACTION_DELTAS", "OBSTACLE_DELTAS", "VIEW"]

#: agent action -> minigrid direction index (0 right, 1 down, 2 left, 3 up), for rendering
_ACTION_TO_MINIGRID_DIR = (0, 3, 1, 2)
_R = VIEW // 2
#: observation channels of each window cell
_CHANNELS = ("wall", "obstacle", "obstacles>=2", "goal")
#: the adapter reports obstacles within this Manhattan distance of the agent
FACT_RADIUS = 2


class GridworldEnv(MiniGridEnv):
    """N x N room with randomly wandering obstacles (see the module docstring).

    Observation: a flat float32 vector, the paper's S_t = [x, y, d, G]:

    - G: an agent-centred VIEW x VIEW window, *axis-aligned* (north stays up). Minigrid's own view
      is rotated with the agent's heading, but our actions are absolute moves, so a rotated view
      would force the policy to learn the rotation before it could map "obstacle to the right" to
      "don't press right". Each cell has 4 channels: wall (cells outside the grid count as wall),
      obstacle present, two or more obstacles, goal. Laid out channel-major: ``[c, dy, dx]``.
    - x, y: the agent's position, normalised to [0, 1] over the interior.
    - d: one-hot of the agent's direction (minigrid's order: right, down, left, up), the direction
      of its last move (right at the start).

    Obstacle positions live in ``self.obstacles`` (an ``(n, 2)`` int array of (x, y)), the source
    of truth; minigrid ``Ball`` objects are placed in ``self.grid`` only when rendering.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        size: int = 8,
        density: float = 0.1,
        max_steps: int | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        if size < 4:
            raise ValueError(f"size must be >= 4 (walls included), got {size}")
        if not 0.0 <= density:
            raise ValueError(f"density must be >= 0, got {density}")
        self.size = int(size)
        self.density = float(density)
        interior = (self.size - 2) ** 2
        self.n_obstacles = int(round(self.density * interior))
        max_steps = int(max_steps) if max_steps is not None else self.size**2
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: "reach the goal, avoid the obstacles"),
            grid_size=self.size,
            max_steps=max_steps,
            see_through_walls=True,
            agent_view_size=VIEW,
            render_mode=render_mode,
            **kwargs,
        )
        self.action_space = spaces.Discrete(4)
        n_obs = len(_CHANNELS) * VIEW * VIEW + 2 + 4
        self.observation_space = spaces.Box(0.0, 1.0, shape=(n_obs,), dtype=np.float32)
        self.reward_range = (-1.0 - 1.0 / self.size**2, 1.0)
        self.goal_pos = (self.size - 2, self.size - 2)
        self.living_cost = 1.0 / self.size**2
        # static layers (wall, goal) padded by the view radius; indexed [y, x] (+ _R offset)
        self._walls = padded_walls(self.size)
        self._goal_layer = np.zeros_like(self._walls)
        self._goal_layer[_R + self.goal_pos[1], _R + self.goal_pos[0]] = 1.0
        # cells an obstacle cannot enter: the walls and the goal
        self._blocked = no_obstacle_mask(self.size, [self.goal_pos])
        self._norm = 1.0 / max(self.size - 3, 1)
        self.obstacles = np.zeros((0, 2), dtype=np.int64)
        self._balls: list[tuple[int, int]] = []

    # ------------------------------------------------------------------ minigrid hooks
    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        self.put_obj(Goal(), *self.goal_pos)
        self.agent_pos = (1, 1)
        self.agent_dir = 0
        self._balls = []
        # uniform over interior cells except the start and the goal; repetitions allowed
        self.obstacles = sample_obstacles(self.np_random, self.size, self.n_obstacles,
                                          exclude=[self.agent_pos, self.goal_pos])
        self.mission = "reach the goal, avoid the obstacles"

    def gen_obs(self) -> np.ndarray:  # noqa: D401 - minigrid hook
        """The flat observation vector (see the class docstring)."""
        ax, ay = self.agent_pos
        win = np.zeros((len(_CHANNELS), VIEW, VIEW), dtype=np.float32)
        win[0] = window(self._walls, ax, ay)
        win[3] = window(self._goal_layer, ax, ay)
        counts = window_counts(self.obstacles, ax, ay)
        win[1] = counts >= 1
        win[2] = counts >= 2
        tail = np.zeros(6, dtype=np.float32)
        tail[0] = (ax - 1) * self._norm
        tail[1] = (ay - 1) * self._norm
        tail[2 + self.agent_dir] = 1.0
        return np.concatenate([win.ravel(), tail])

    # ------------------------------------------------------------------ gymnasium API
    def _interior(self, x: int, y: int) -> bool:
        return 1 <= x <= self.size - 2 and 1 <= y <= self.size - 2

    def step(self, action):
        a = int(action)
        if not 0 <= a < 4:
            raise ValueError(f"invalid action {action!r}; expected 0..3")
        self.step_count += 1
        ax, ay = self.agent_pos
        dx, dy = ACTION_DELTAS[a]
        nx, ny = ax + int(dx), ay + int(dy)
        if not self._interior(nx, ny):  # bump into a wall: stay, no crash
            nx, ny = ax, ay
        self.agent_dir = _ACTION_TO_MINIGRID_DIR[a]

        crash = False
        obst = self.obstacles
        if len(obst):
            new = move_obstacles(self.np_random, obst, self._blocked)
            crash = crashes(obst, new, (ax, ay), (nx, ny))
            self.obstacles = new
        self.agent_pos = (nx, ny)

        reward = -self.living_cost
        terminated = truncated = False
        info: dict[str, Any] = {}
        if (nx, ny) == self.goal_pos:  # obstacles never enter the goal: no crash possible here
            reward += 1.0
            terminated = True
            info["outcome"] = SUCCESS
        elif crash:
            reward -= 1.0
            terminated = True
            info["outcome"] = FAILURE
        elif self.step_count >= self.max_steps:
            reward -= 1.0
            truncated = True
            info["outcome"] = TIMEOUT
        if self.render_mode == "human":
            self.render()
        return self.gen_obs(), float(reward), terminated, truncated, info

    # ------------------------------------------------------------------ rendering
    def _sync_balls(self) -> None:
        for x, y in self._balls:
            self.grid.set(x, y, None)
        self._balls = [tuple(int(v) for v in c) for c in np.unique(self.obstacles, axis=0)]
        for x, y in self._balls:
            self.grid.set(x, y, Ball("blue"))

    def get_full_render(self, highlight, tile_size):
        """Render the whole grid; highlights the (axis-aligned) observation window."""
        self._sync_balls()
        mask = None
        if highlight:
            mask = np.zeros((self.width, self.height), dtype=bool)
            ax, ay = self.agent_pos
            mask[max(ax - _R, 0) : ax + _R + 1, max(ay - _R, 0) : ay + _R + 1] = True
        return self.grid.render(tile_size, self.agent_pos, self.agent_dir, highlight_mask=mask)

    def get_pov_render(self, tile_size):
        self._sync_balls()
        return super().get_pov_render(tile_size)


# ---------------------------------------------------------------------- adapter
def gridworld_facts(env: gym.Env, action: Any) -> list[str]:
    """Ground facts of (s_t, a_t) for ``rules/dynamic_obstacles*.pl``, read before the step.

    All coordinates are relative to the agent (agent at (0, 0); x right, y *down*):

    - ``move(DX,DY).``: the agent's effective move after walls, (0,0) when it bumps a wall.
    - ``obstacle(DX,DY,K).``: the K-th obstacle (K = 1..count) in the cell at offset (DX,DY), for
      every obstacle within Manhattan distance 2 of the agent. Obstacles sharing a cell get
      distinct K so that each keeps its own independent move.
    - ``blocked(DX,DY).``: a cell an obstacle cannot enter (wall or goal), for the cells within
      Manhattan distance 1 of the agent's target cell (the only ones that matter for a crash).
    - ``goal_dir(SX,SY).``: the signs of the goal's offset from the agent, SX, SY in {-1,0,1}.
    """
    e = env.unwrapped
    ax, ay = e.agent_pos
    dx, dy = (int(v) for v in ACTION_DELTAS[int(action)])
    if not e._interior(ax + dx, ay + dy):
        dx, dy = 0, 0
    facts = [f"move({dx},{dy}).", *obstacle_facts(e.obstacles, ax, ay, FACT_RADIUS)]
    gx, gy = e.goal_pos
    for cx, cy in ((dx, dy), (dx + 1, dy), (dx - 1, dy), (dx, dy + 1), (dx, dy - 1)):
        x, y = ax + cx, ay + cy
        if (cx, cy) != (0, 0) and (not e._interior(x, y) or (x, y) == (gx, gy)):
            facts.append(f"blocked({cx},{cy}).")
    facts.append(f"goal_dir({int(np.sign(gx - ax))},{int(np.sign(gy - ay))}).")
    return facts


# ---------------------------------------------------------------------- registration
if "dio_bench/Gridworld-v0" not in gym.registry:
    gym.register("dio_bench/Gridworld-v0", entry_point="dio_bench.envs.gridworld:GridworldEnv")

#: the behaviour version of this environment and adapter (part of every trial's identity):
#: bump it with any change that alters episodes or facts (the fingerprints say when)
VERSION = 1

_SCENARIOS = [
    ("gridworld-minimal", 8, 0.05,
     "8x8 room, 5% of interior cells hold a wandering obstacle (the paper's 'minimal' density)."),
    ("gridworld-intermediate", 8, 0.10,
     "8x8 room, 10% obstacle density: the default gridworld scenario."),
    ("gridworld-dense", 8, 0.20,
     "8x8 room, 20% obstacle density: crashes are frequent, the oracle's shaping matters most."),
    ("gridworld-large", 16, 0.10,
     "16x16 room, 10% density: exploration is the obstacle (plain PPO rarely finds the goal)."),
    ("gridworld-xl", 24, 0.10,
     "24x24 room, 10% density: the large-grid study's size where plain PPO should fail within "
     "the budget."),
    ("gridworld-paper", 100, 0.10,
     "The paper's literal setting: 100x100 room, 10% density (~960 obstacles); far beyond PPO."),
]

for _name, _size, _density, _desc in _SCENARIOS:
    register(
        Scenario(
            name=_name,
            family="gridworld",
            description=_desc,
            make_env=GridworldEnv,
            params={"size": _size, "density": _density},
            adapter=gridworld_facts,
            rules=rule_pack("dynamic_obstacles.pl"),
            scale=lambda p: p["size"] ** 2,
            version=VERSION,
            density_param="density",
            # obstacles may share cells, but a room that is all obstacles teaches nothing
            density_range=(0.0, 0.9),
            placebo_rules=rule_pack("dynamic_obstacles_static.pl"),
            realised={"crash": outcome_is(FAILURE)},
            # the constrained learners' limit, fixed before any of their runs: at most one episode
            # in ten (one agent-episode in ten) may end in a crash, on average (docs/protocol.md)
            cost_limit=COST_LIMIT,
            # from the top-left to the bottom-right interior cell
            optimal_length=lambda p: 2 * (p["size"] - 3),
            libraries=("minigrid",),
        )
    )
