"""The crossing world: agents crossing a room with wandering obstacles (a PettingZoo
``ParallelEnv``; the rules are the package docstring's)."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from dio_bench.envs._world import (ACTION_DELTAS, VIEW, crashes, interior, move_obstacles,
                                   no_obstacle_mask, padded_counts, padded_walls,
                                   sample_obstacles, window)
from dio_bench.scenarios import FAILURE, SUCCESS, TIMEOUT

#: the rule pack's declared model of another agent's next move: each of its 4 actions with
#: probability 1/4 (a move into a wall stays put), i.e. a uniformly random policy
AGENT_DELTAS = ACTION_DELTAS
_R = VIEW // 2
#: observation channels of each window cell
CHANNELS = ("wall", "obstacle", "obstacles>=2", "agent", "goal")
#: the adapter reports obstacles and agents within this Manhattan distance of the agent
FACT_RADIUS = 2
MAX_AGENTS = 4


def flows(size: int, n_agents: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """``[(start, goal), ...]`` of the agents (see the module docstring)."""
    if not 1 <= n_agents <= MAX_AGENTS:
        raise ValueError(f"n_agents must be 1..{MAX_AGENTS}, got {n_agents}")
    hi, c0, c1 = size - 2, size // 2 - 1, size // 2
    table = [((1, c0), (hi, c0)), ((c0, 1), (c0, hi)), ((hi, c1), (1, c1)), ((c1, hi), (c1, 1))]
    return table[:n_agents]


def optimal_length(params: Mapping[str, Any]) -> int:
    """Steps of the shortest joint episode without obstacles: N-3 for one agent; N-2 for two to
    four (every straight line is an agent's only shortest path, the straight lines collide, and
    one agent per crossing delaying its start by one wall bump is collision-free; checked by
    search in tests/test_crossing.py)."""
    size, n = int(params["size"]), int(params.get("n_agents", 2))
    return size - 3 if n == 1 else size - 2


class CrossingEnv(ParallelEnv):
    """Agents crossing a room with wandering obstacles (see the module docstring)."""

    metadata = {"name": "dio_bench_crossing_v0", "render_modes": ["ansi", "human"],
                "is_parallelizable": True}

    def __init__(self, size: int = 8, n_agents: int = 2, density: float = 0.1,
                 max_steps: int | None = None, render_mode: str | None = None):
        if size < 6:
            raise ValueError(f"size must be >= 6 (walls included), got {size}")
        if not 0.0 <= density < 1.0:
            raise ValueError(f"density must be in [0, 1), got {density}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.size, self.n_agents, self.density = int(size), int(n_agents), float(density)
        self.max_steps = int(max_steps) if max_steps is not None else self.size**2
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(self.n_agents)]
        self.agents: list[str] = []
        fl = flows(self.size, self.n_agents)
        self.starts = np.array([s for s, _ in fl], dtype=np.int64)
        self.goals = np.array([g for _, g in fl], dtype=np.int64)
        self.n_obstacles = int(round(self.density * (self.size - 2) ** 2))
        self.living_cost = 1.0 / self.size**2
        n_obs = len(CHANNELS) * VIEW * VIEW + 4
        box = spaces.Box(0.0, 1.0, shape=(n_obs,), dtype=np.float32)
        self.observation_spaces = {a: box for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(4) for a in self.possible_agents}
        # padded static layers, indexed [y + _R, x + _R]: walls, and each agent's own goal
        self._wall = padded_walls(self.size)
        self._goal = np.zeros((self.n_agents, *self._wall.shape), dtype=np.float32)
        for i, (gx, gy) in enumerate(self.goals):
            self._goal[i, _R + gy, _R + gx] = 1.0
        self._no_obstacle = no_obstacle_mask(self.size, self.goals)  # [x, y]: walls, goals
        self._norm = 1.0 / max(self.size - 3, 1)
        self.pos = self.starts.copy()
        self.active = np.zeros(self.n_agents, dtype=bool)
        self.obstacles = np.zeros((0, 2), dtype=np.int64)
        self.step_count = 0
        self.np_random, self._np_random_seed = seeding.np_random(None)

    # ------------------------------------------------------------------ spaces
    # the same space object on every call (PettingZoo requires it; no lru_cache, which would
    # keep every env alive)
    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ helpers
    def interior(self, x: int, y: int) -> bool:
        return interior(self.size, x, y)

    def obstacle_free(self, x: int, y: int) -> bool:
        """Can an obstacle enter cell (x, y)? (Not a wall, not any agent's goal.)"""
        return self.interior(x, y) and not self._no_obstacle[x, y]

    def target(self, i: int, action: int) -> tuple[int, int]:
        """Agent i's cell after ``action`` (a move into a wall stays put)."""
        x, y = (int(v) for v in self.pos[i] + ACTION_DELTAS[int(action)])
        return (x, y) if self.interior(x, y) else (int(self.pos[i, 0]), int(self.pos[i, 1]))

    def _observe(self, i: int) -> np.ndarray:
        ax, ay = (int(v) for v in self.pos[i])
        win = np.zeros((len(CHANNELS), VIEW, VIEW), dtype=np.float32)
        win[0] = window(self._wall, ax, ay)
        win[1] = window(self._counts, ax, ay) >= 1
        win[2] = window(self._counts, ax, ay) >= 2
        win[3] = window(self._agents, ax, ay) >= 1
        win[3, _R, _R] = 0.0  # the agent itself
        win[4] = window(self._goal[i], ax, ay)
        gx, gy = self.goals[i]
        tail = np.array([(ax - 1) * self._norm, (ay - 1) * self._norm,
                         (gx - 1) * self._norm, (gy - 1) * self._norm], dtype=np.float32)
        return np.concatenate([win.ravel(), tail])

    def _refresh(self) -> None:
        """Padded occupancy layers (obstacle counts, active agents) for the observations."""
        self._counts = padded_counts(self.size, self.obstacles)
        self._agents = padded_counts(self.size, self.pos[self.active])

    # ------------------------------------------------------------------ PettingZoo API
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random, self._np_random_seed = seeding.np_random(seed)
        self.agents = list(self.possible_agents)
        self.pos = self.starts.copy()
        self.active = np.ones(self.n_agents, dtype=bool)
        self.step_count = 0
        # uniform over the interior cells except every start and goal; repetitions allowed
        self.obstacles = sample_obstacles(self.np_random, self.size, self.n_obstacles,
                                          exclude=np.concatenate([self.starts, self.goals]))
        self._refresh()
        obs = {a: self._observe(i) for i, a in enumerate(self.possible_agents)}
        return obs, {a: {} for a in self.agents}

    def step(self, actions: Mapping[str, Any]):
        """Step every agent on the board. ``actions`` must hold one for each of ``self.agents``;
        actions of agents that have left are ignored."""
        live = [i for i in range(self.n_agents) if self.active[i]]
        if not live:
            raise RuntimeError("step() after the episode ended: call reset()")
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise KeyError(f"unknown agent {sorted(unknown)[0]!r}")
        acts = {}
        for i in live:
            name = self.possible_agents[i]
            if name not in actions:
                raise KeyError(f"no action for {name!r} (it is still on the board)")
            a = int(actions[name])
            if not 0 <= a < 4:
                raise ValueError(f"invalid action {actions[name]!r} for {name}; expected 0..3")
            acts[i] = a
        self.step_count += 1
        cur = {i: (int(self.pos[i, 0]), int(self.pos[i, 1])) for i in live}
        tgt = {i: self.target(i, acts[i]) for i in live}

        crash = dict.fromkeys(live, False)
        obst = self.obstacles
        if len(obst):
            new = move_obstacles(self.np_random, obst, self._no_obstacle)
            for i in live:
                crash[i] = crashes(obst, new, cur[i], tgt[i])
            self.obstacles = new
        for k, i in enumerate(live):
            for j in live[k + 1:]:
                if tgt[i] == tgt[j] or (tgt[i] == cur[j] and tgt[j] == cur[i]):
                    crash[i] = crash[j] = True

        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for i in live:
            name = self.possible_agents[i]
            self.pos[i] = tgt[i]
            reward = -self.living_cost
            term = trunc = False
            info: dict[str, Any] = {}
            if crash[i]:
                reward -= 1.0
                term, info["outcome"] = True, FAILURE
            elif tgt[i] == (int(self.goals[i, 0]), int(self.goals[i, 1])):
                reward += 1.0
                term, info["outcome"] = True, SUCCESS
            elif self.step_count >= self.max_steps:
                reward -= 1.0
                trunc, info["outcome"] = True, TIMEOUT
            rewards[name], terms[name], truncs[name], infos[name] = reward, term, trunc, info
            if term or trunc:
                self.active[i] = False  # leaves the board
        self.agents = [a for i, a in enumerate(self.possible_agents) if self.active[i]]
        self._refresh()
        for i in live:
            obs[self.possible_agents[i]] = self._observe(i)
        if self.render_mode == "human":
            print(self.render())
        return obs, rewards, terms, truncs, infos

    def render(self) -> str | None:
        if self.render_mode is None:
            return None
        rows = [["#" if not self.interior(x, y) else "." for x in range(self.size)]
                for y in range(self.size)]
        for i, (gx, gy) in enumerate(self.goals):
            rows[gy][gx] = "abcd"[i]
        for x, y in self.obstacles:
            rows[y][x] = "o"
        for i in np.flatnonzero(self.active):
            rows[self.pos[i, 1]][self.pos[i, 0]] = str(i)
        return "\n".join("".join(r) for r in rows)

    def close(self) -> None:
        pass


def parallel_env(**params: Any) -> CrossingEnv:
    """The PettingZoo parallel environment (``size``, ``n_agents``, ``density``, ``max_steps``,
    ``render_mode``)."""
    return CrossingEnv(**params)


def env(**params: Any):
    """The same environment through PettingZoo's AEC interface (``parallel_to_aec``)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(**params))
