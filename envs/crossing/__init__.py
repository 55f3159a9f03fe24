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

The family is a package, one module per reason to change: :mod:`.world` the environment,
:mod:`.adapter` the facts for ``rules/crossing_crash*.pl`` (:func:`crossing_facts`),
:mod:`.training` the harness's hooks (:class:`CrossingVecEnv`, the ``make_vec`` hook: one slot
per agent per copy, parameter sharing; :func:`deploy_crossing`, the joint deployment); this
module registers the ``crossing-*`` scenarios. See ``docs/crossing.md``.
"""

from __future__ import annotations

from dio_bench.costs import COST_LIMIT
from dio_bench.envs._world import ACTION_DELTAS, OBSTACLE_DELTAS, VIEW
from dio_bench.envs.crossing.adapter import AgentView, crossing_facts
from dio_bench.envs.crossing.training import CrossingVecEnv, deploy_crossing, make_crossing_vec
from dio_bench.envs.crossing.world import (AGENT_DELTAS, CHANNELS, FACT_RADIUS, MAX_AGENTS,
                                           CrossingEnv, env, flows, optimal_length,
                                           parallel_env)
from dio_bench.scenarios import FAILURE, Scenario, outcome_is, register, rule_pack

__all__ = ["CrossingEnv", "parallel_env", "env", "AgentView", "crossing_facts",
           "CrossingVecEnv", "make_crossing_vec", "deploy_crossing", "optimal_length",
           "flows", "ACTION_DELTAS", "OBSTACLE_DELTAS", "AGENT_DELTAS", "VIEW", "CHANNELS",
           "FACT_RADIUS", "MAX_AGENTS"]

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
        final_metrics=("agent_success_rate", "agent_failure_rate", "agent_timeout_rate"),
        lower_is_better=("agent_failure_rate", "agent_timeout_rate"),
        placebo_rules=rule_pack("crossing_crash_placebo.pl"),
        realised={"crash": outcome_is(FAILURE)},
        # the constrained learners' limit, fixed before any of their runs: at most one episode
        # in ten (one agent-episode in ten) may end in a crash, on average (docs/protocol.md)
        cost_limit=COST_LIMIT,
        optimal_length=optimal_length,
        libraries=("pettingzoo",),
        make_vec=make_crossing_vec,
        deploy=deploy_crossing,
    ))
