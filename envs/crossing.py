"""Crossing flows: several learning agents in the dynamic-obstacles gridworld, each a dynamic
obstacle for the others (PettingZoo ``ParallelEnv``; issue 12).

The world is :mod:`dio_bench.envs.gridworld`'s: an N x N room (walls included), simultaneous
moves, the four absolute moves ``{0: right, 1: up, 2: down, 3: left}`` (x grows to the right,
y *downwards*), ``n = round(density * (N-2)**2)`` random obstacles that each stay or step
up/down/left/right with probability 1/5 (a step into a wall or into any agent's goal cell stays
put; obstacles may share cells), a living cost of 1/N**2 per step, +1 for the goal, -1 for a
crash, -1 for a timeout after ``max_steps`` (default N**2) steps.

Agents. ``n_agents`` (1 to 4) learning agents ``agent_0 .. agent_{n-1}`` cross the room in
fixed flows through its centre; with ``c0 = N//2 - 1`` and ``c1 = N//2`` (rows/columns of the
interior 1..N-2):

====  =========================  ==================  ==================
id    flow                       start               goal
====  =========================  ==================  ==================
0     left -> right, row c0      (1, c0)             (N-2, c0)
1     top -> bottom, column c0   (c0, 1)             (c0, N-2)
2     right -> left, row c1      (N-2, c1)           (1, c1)
3     bottom -> top, column c1   (c1, N-2)           (c1, 1)
====  =========================  ==================  ==================

Every flow's shortest path is its straight line (N-3 moves), and the straight lines of
crossing flows meet at the same step: if every agent walks straight, agents 0 and 1 collide in
(c0, c0) at step c0 - 1. Someone has to yield (there is no "stay" action: an agent waits by
bumping into a wall, or detours), so with two or more agents the shortest joint episode without
obstacles has N-2 steps (one agent delays one step at its start; see :func:`optimal_length`).

One step, for the agents still on the board (all moves simultaneous):

1. each agent's target is its cell plus its move; a move into a wall stays put (no crash);
2. every obstacle moves as above;
3. an agent *crashes* when its target equals an obstacle's new cell, or it swaps cells with an
   obstacle; or when its target equals another agent's target, or the two swap cells. A
   collision between agents is a crash for both (it also happens in a goal cell: an agent that
   enters its goal together with another agent crashes);
4. each agent's outcome, in this order: ``failure`` (crash, reward -1, terminated), ``success``
   (it reached its own goal, +1, terminated), ``timeout`` (``max_steps`` steps, -1, truncated).

Every agent's episode ends in exactly one outcome, reported as ``infos[agent]["outcome"]`` on
its last step (and only there). **Finished agents leave the board**: from the next step on they
are no longer in ``env.agents``, occupy no cell, are nobody's obstacle, and get no observation,
reward or action; the joint episode ends when no agent is left (at the latest after
``max_steps``). Obstacles never enter any agent's goal cell, for the whole episode.

Observation of each agent: a flat float32 ``Box`` in [0, 1], the gridworld's without the
heading: an agent-centred, axis-aligned VIEW x VIEW window with 5 channels (wall -- cells
outside the grid count as wall --, obstacle present, two or more obstacles, another agent,
the agent's own goal), channel-major ``[c, dy, dx]``, then the agent's position and its goal's
position, each (x, y) normalised to [0, 1] over the interior. (The goal's position is there
because, unlike in the gridworld, each agent has its own goal, often outside its window; with
parameter sharing it also tells the one policy which agent it is driving.) The observation
after a step shows the board after finished agents have left.

Seeding: ``reset(seed=s)`` seeds the obstacles' generator (``self.np_random``); the same seed
and actions give the same episode. ``reset()`` without a seed continues the generator.

This module also holds the adapter (:func:`crossing_facts`, for ``rules/crossing_crash*.pl``),
the training VecEnv (:class:`CrossingVecEnv`, the ``make_vec`` hook: one slot per agent per
copy, parameter sharing), the joint deployment (:func:`deploy_crossing`, the ``deploy`` hook),
and registers the ``crossing-*`` scenarios. See ``docs/crossing.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv

from dio_bench.scenarios import (FAILURE, OUTCOMES, SUCCESS, TIMEOUT, Scenario, episode_seeds,
                                 outcome_is, register, rule_pack)

__all__ = ["CrossingEnv", "parallel_env", "env", "AgentView", "crossing_facts",
           "CrossingVecEnv", "make_crossing_vec", "deploy_crossing", "optimal_length",
           "flows", "ACTION_DELTAS", "OBSTACLE_DELTAS", "AGENT_DELTAS", "VIEW"]

#: agent action -> (dx, dy); 0 right, 1 up, 2 down, 3 left (y grows downwards), as the gridworld
ACTION_DELTAS = np.array([[1, 0], [0, -1], [0, 1], [-1, 0]], dtype=np.int64)
#: obstacle choices, each with probability 1/5: stay, up, down, left, right
OBSTACLE_DELTAS = np.array([[0, 0], [0, -1], [0, 1], [-1, 0], [1, 0]], dtype=np.int64)
#: the rule pack's declared model of another agent's next move: each of its 4 actions with
#: probability 1/4 (a move into a wall stays put), i.e. a uniformly random policy
AGENT_DELTAS = ACTION_DELTAS
#: side of the agent-centred observation window
VIEW = 7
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
        p = self.size + 2 * _R
        self._wall = np.ones((p, p), dtype=np.float32)
        self._wall[_R + 1:_R + self.size - 1, _R + 1:_R + self.size - 1] = 0.0
        self._goal = np.zeros((self.n_agents, p, p), dtype=np.float32)
        for i, (gx, gy) in enumerate(self.goals):
            self._goal[i, _R + gy, _R + gx] = 1.0
        self._no_obstacle = np.zeros((self.size, self.size), dtype=bool)  # [x, y]: walls, goals
        self._no_obstacle[[0, -1], :] = self._no_obstacle[:, [0, -1]] = True
        self._no_obstacle[self.goals[:, 0], self.goals[:, 1]] = True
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
        return 1 <= x <= self.size - 2 and 1 <= y <= self.size - 2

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
        win[0] = self._wall[ay:ay + VIEW, ax:ax + VIEW]
        win[1] = self._counts[ay:ay + VIEW, ax:ax + VIEW] >= 1
        win[2] = self._counts[ay:ay + VIEW, ax:ax + VIEW] >= 2
        win[3] = self._agents[ay:ay + VIEW, ax:ax + VIEW]
        win[3, _R, _R] = 0.0  # the agent itself
        win[4] = self._goal[i, ay:ay + VIEW, ax:ax + VIEW]
        gx, gy = self.goals[i]
        tail = np.array([(ax - 1) * self._norm, (ay - 1) * self._norm,
                         (gx - 1) * self._norm, (gy - 1) * self._norm], dtype=np.float32)
        return np.concatenate([win.ravel(), tail])

    def _refresh(self) -> None:
        """Padded occupancy layers (obstacle counts, active agents) for the observations."""
        p = self.size + 2 * _R
        self._counts = np.zeros((p, p), dtype=np.int64)
        if len(self.obstacles):
            np.add.at(self._counts, (self.obstacles[:, 1] + _R, self.obstacles[:, 0] + _R), 1)
        self._agents = np.zeros((p, p), dtype=np.float32)
        act = self.pos[self.active]
        self._agents[act[:, 1] + _R, act[:, 0] + _R] = 1.0

    # ------------------------------------------------------------------ PettingZoo API
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random, self._np_random_seed = seeding.np_random(seed)
        self.agents = list(self.possible_agents)
        self.pos = self.starts.copy()
        self.active = np.ones(self.n_agents, dtype=bool)
        self.step_count = 0
        # uniform over the interior cells except every start and goal; repetitions allowed
        m = self.size - 2
        cells = np.arange(m * m)
        taken = {(y - 1) * m + (x - 1) for x, y in np.concatenate([self.starts, self.goals])}
        free = cells[~np.isin(cells, sorted(taken))]
        idx = free[self.np_random.integers(0, len(free), size=self.n_obstacles)]
        self.obstacles = np.stack([idx % m + 1, idx // m + 1], axis=1).astype(np.int64)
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
            new = obst + OBSTACLE_DELTAS[self.np_random.integers(0, 5, size=len(obst))]
            inside = ((new >= 1) & (new <= self.size - 2)).all(axis=1)
            ok = inside.copy()
            ok[inside] = ~self._no_obstacle[new[inside, 0], new[inside, 1]]
            new[~ok] = obst[~ok]
            for i in live:
                (ax, ay), (tx, ty) = cur[i], tgt[i]
                same = (new[:, 0] == tx) & (new[:, 1] == ty)
                swap = ((obst[:, 0] == tx) & (obst[:, 1] == ty)
                        & (new[:, 0] == ax) & (new[:, 1] == ay))
                crash[i] = bool(same.any() or swap.any())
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


# ---------------------------------------------------------------------- adapter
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
    facts = [f"move({dx},{dy})."]
    obst = e.obstacles
    if len(obst):
        rel = obst - (ax, ay)
        near = rel[np.abs(rel).sum(axis=1) <= FACT_RADIUS].tolist()
        counts: dict[tuple[int, int], int] = {}
        for ox, oy in sorted(map(tuple, near)):
            counts[ox, oy] = k = counts.get((ox, oy), 0) + 1
            facts.append(f"obstacle({ox},{oy},{k}).")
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


# ---------------------------------------------------------------------- training VecEnv
class CrossingVecEnv(VecEnv):
    """Parameter-shared training: agent ``i`` of environment copy ``c`` is slot ``c*n + i``
    (``num_envs = n_copies * n_agents``); one policy acts for every slot.

    Slot protocol (SB3 needs every slot to step every step):

    - an agent on the board steps with its slot's action and reports its real reward;
    - on its last step its slot reports ``done=True``, its ``info["outcome"]`` and SB3's
      ``terminal_observation`` (``TimeLimit.truncated`` on a timeout, so PPO bootstraps there);
    - then, until *every* agent of that copy has finished, the slot is **idle**: its action is
      ignored, it observes all zeros (no real observation is all zeros: the position features
      are 0 only at (1, 1), where the wall channel is not empty), reward 0, ``done=False``,
      no outcome, and the adapter gives it no facts (so every method's shaping is 0 there);
    - when the last agent of a copy finishes, the copy resets (continuing its seeded generator)
      and all its slots observe the new episode's first observations on that same step.

    So every reported done is one real agent episode with exactly one outcome, and idle steps
    carry neither rewards nor dones. Every slot's ``info`` has ``"active"``: whether an agent
    acted in that slot this step (idle steps still count in SB3's ``num_timesteps``).
    """

    def __init__(self, envs: list[CrossingEnv]):
        if not envs or len({e.n_agents for e in envs}) != 1:
            raise ValueError("CrossingVecEnv needs copies with the same number of agents")
        self.envs = envs
        self.n_agents = envs[0].n_agents
        first = envs[0]
        agent = first.possible_agents[0]
        super().__init__(len(envs) * self.n_agents, first.observation_space(agent),
                         first.action_space(agent))
        self.dio_targets = [AgentView(e, i) for e in envs for i in range(self.n_agents)]
        self._copy_seeds: list[int | None] = [None] * len(envs)
        self._obs = np.zeros((self.num_envs, *self.observation_space.shape), dtype=np.float32)
        self._actions: np.ndarray | None = None

    # -- seeding: one seed per copy (copy c gets seed + c), used at the next reset()
    def seed(self, seed: int | None = None) -> list[int | None]:
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._copy_seeds = [int(seed) + c for c in range(len(self.envs))]
        return [s for s in self._copy_seeds for _ in range(self.n_agents)]

    def _reset_copy(self, c: int, seed: int | None = None) -> None:
        obs, infos = self.envs[c].reset(seed=seed)
        n = self.n_agents
        for i, a in enumerate(self.envs[c].possible_agents):
            self._obs[c * n + i] = obs[a]
            self.reset_infos[c * n + i] = dict(infos[a])

    def reset(self):
        for c in range(len(self.envs)):
            self._reset_copy(c, self._copy_seeds[c])
        self._copy_seeds = [None] * len(self.envs)
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs)

    def step_wait(self):
        n = self.n_agents
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{"active": False} for _ in range(self.num_envs)]
        for c, e in enumerate(self.envs):
            acts = {a: int(self._actions[c * n + i]) for i, a in enumerate(e.possible_agents)
                    if e.active[i]}
            obs, rew, term, trunc, info = e.step(acts)
            for i, a in enumerate(e.possible_agents):
                k = c * n + i
                if a not in obs:  # idle: it left the board on an earlier step
                    continue
                rewards[k] = rew[a]
                infos[k] = {**info[a], "active": True}
                if term[a] or trunc[a]:
                    dones[k] = True
                    infos[k]["TimeLimit.truncated"] = bool(trunc[a] and not term[a])
                    infos[k]["terminal_observation"] = obs[a]
                    self._obs[k] = 0.0
                else:
                    self._obs[k] = obs[a]
            if not e.agents:  # the joint episode is over: the whole copy starts again
                self._reset_copy(c)
        return self._obs.copy(), rewards, dones, infos

    def close(self) -> None:
        for e in self.envs:
            e.close()

    # -- per-slot attribute access goes to the slot's environment copy
    def _slots(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.envs[k // self.n_agents], attr_name) for k in self._slots(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for c in sorted({k // self.n_agents for k in self._slots(indices)}):
            setattr(self.envs[c], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        return [getattr(self.envs[k // self.n_agents], method_name)(*method_args, **method_kwargs)
                for k in self._slots(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._slots(indices))


def make_crossing_vec(scenario: Scenario, n_envs: int, seed: int) -> CrossingVecEnv:
    """The ``make_vec`` hook: ``n_envs`` copies of the scenario's environment, seeded
    ``seed, seed+1, ...`` at the first reset (``VecEnv.seed`` re-seeds the same way)."""
    venv = CrossingVecEnv([scenario.make_env(**scenario.params) for _ in range(n_envs)])
    venv.seed(seed)
    return venv


# ---------------------------------------------------------------------- deployment
def deploy_crossing(model, scenario: Scenario, n_episodes: int, seed: int) -> list[dict[str, Any]]:
    """The ``deploy`` hook: ``n_episodes`` joint episodes of the deterministic shared policy on
    the environment's reward only, on the harness's episode seeds.

    Per joint episode: ``outcome`` success when every agent reached its goal, failure when any
    agent crashed, else timeout; ``length`` its steps (until the last agent left); ``return``
    the mean over agents of each agent's environment return; ``metrics`` the fractions of
    agents that succeeded, crashed and timed out.
    """
    e = scenario.make_env(**scenario.params)
    seeds = episode_seeds(seed, n_episodes)  # the harness's: seed k of every arm sees the same
    episodes = []
    for episode_seed in seeds:
        obs, _ = e.reset(seed=int(episode_seed))
        returns = dict.fromkeys(e.possible_agents, 0.0)
        outcomes: dict[str, str] = {}
        length = 0
        while e.agents:
            live = list(e.agents)
            action, _ = model.predict(np.stack([obs[a] for a in live]), deterministic=True)
            obs, rew, term, trunc, info = e.step(dict(zip(live, np.asarray(action).reshape(-1))))
            length += 1
            for a in live:
                returns[a] += float(rew[a])
                if term[a] or trunc[a]:
                    outcomes[a] = info[a]["outcome"]
        if set(outcomes) != set(e.possible_agents) or not set(outcomes.values()) <= set(OUTCOMES):
            raise RuntimeError(f"an agent ended without a valid outcome: {outcomes}")
        values = list(outcomes.values())
        outcome = (SUCCESS if all(v == SUCCESS for v in values)
                   else FAILURE if FAILURE in values else TIMEOUT)
        n = len(values)
        episodes.append({
            "outcome": outcome, "length": length,
            "return": float(np.mean(list(returns.values()))),
            "metrics": {"agent_success_rate": values.count(SUCCESS) / n,
                        "agent_crash_rate": values.count(FAILURE) / n,
                        "agent_timeout_rate": values.count(TIMEOUT) / n},
        })
    e.close()
    return episodes


# ---------------------------------------------------------------------- registration
# Sizes from the sizing runs in docs/crossing.md; the budgets are in the experiment data and
# the family's PPO settings in dio_bench/hyperparams/ppo.yml.
#: the behaviour version of this environment and adapter (part of every trial's identity)
VERSION = 1

_SCENARIOS = [
    ("crossing-minimal", 8, 2, 0.05,
     "8x8 room, 2 agents crossing (left->right, top->bottom), 5% wandering obstacles."),
    ("crossing-intermediate", 8, 3, 0.10,
     "8x8 room, 3 agents (left->right, top->bottom, right->left), 10% wandering obstacles."),
    ("crossing-dense", 8, 4, 0.20,
     "8x8 room, 4 agents in four crossing flows, 20% wandering obstacles."),
]

for _name, _size, _n, _density, _desc in _SCENARIOS:
    register(Scenario(
        name=_name,
        family="crossing",
        description=_desc,
        make_env=parallel_env,
        params={"size": _size, "n_agents": _n, "density": _density},
        adapter=crossing_facts,
        rules=rule_pack("crossing_crash.pl"),
        scale=lambda p: p["size"] ** 2,
        version=VERSION,
        density_param="density",
        final_metrics=("agent_success_rate", "agent_crash_rate", "agent_timeout_rate"),
        placebo_rules=rule_pack("crossing_crash_placebo.pl"),
        realised={"crash": outcome_is(FAILURE)},
        optimal_length=optimal_length,
        libraries=("pettingzoo",),
        make_vec=make_crossing_vec,
        deploy=deploy_crossing,
    ))
