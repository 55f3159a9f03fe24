"""crossing-* scenarios (issue 12): the PettingZoo environment, its rule packs, the training
VecEnv (make_vec hook) and the joint deployment (deploy hook).

The rule pack is calibrated as the gridworld's (tests/test_rules_gridworld.py): P(crash) from
ProbLog (rebuilt per state: the reference semantics) and from the compiled oracle must equal an
exact enumeration of the other movers' moves written here independently of the env and of the
rules (obstacles: the env's dynamics; other agents: the declared uniform model), and the crash
frequency of stepped, independently seeded deep copies of the env in which the other agents
follow that model.
"""

from __future__ import annotations

import copy
import itertools
import warnings

import numpy as np
import pytest
from problog import get_evaluatable
from problog.program import PrologString

from dio_bench import Oracle, algorithms
from dio_bench.envs.crossing import (CHANNELS, VIEW, AgentView, CrossingEnv, CrossingVecEnv,
                                     crossing_facts, deploy_crossing, flows, make_crossing_vec,
                                     optimal_length, parallel_env)
from dio_bench.experiments import budgets
from dio_bench.oracle.rulepack import RulePack
from dio_bench.scenarios import FAILURE, OUTCOMES, SUCCESS, TIMEOUT, get, rule_pack

RIGHT, UP, DOWN, LEFT = 0, 1, 2, 3
MOVES = {RIGHT: (1, 0), UP: (0, -1), DOWN: (0, 1), LEFT: (-1, 0)}
OBSTACLE_MOVES = np.array([(0, 0), (0, -1), (0, 1), (-1, 0), (1, 0)])  # 1/5 each
AGENT_MODEL = np.array([(1, 0), (0, -1), (0, 1), (-1, 0)])              # declared: 1/4 each
PACK = rule_pack("crossing_crash.pl")
PLACEBO = rule_pack("crossing_crash_placebo.pl")
SCENARIOS = ("crossing-minimal", "crossing-intermediate", "crossing-dense")


# ---------------------------------------------------------------- helpers
def state(agents, obstacles=(), size=8, n_agents=None) -> CrossingEnv:
    """A hand-made state: ``agents`` maps agent index -> (x, y), or None for one that left."""
    n = n_agents or len(agents)
    env = CrossingEnv(size=size, n_agents=n, density=0.0)
    env.reset(seed=0)
    for i in range(n):
        p = agents[i] if i < len(agents) else None
        env.active[i] = p is not None
        if p is not None:
            env.pos[i] = p
    env.agents = [a for i, a in enumerate(env.possible_agents) if env.active[i]]
    env.obstacles = np.array(obstacles, dtype=np.int64).reshape(-1, 2)
    env._refresh()
    return env


def problog(pack, facts) -> float:
    text = RulePack.from_file(pack).program_text + "\n" + "\n".join(facts) + "\nquery(crash).\n"
    result = get_evaluatable("sdd").create_from(PrologString(text)).evaluate()
    return float(next(iter(result.values()))) if result else 0.0


def interior(size, x, y):
    return 1 <= x <= size - 2 and 1 <= y <= size - 2


def exact_crash(env: CrossingEnv, i: int, action: int) -> float:
    """Exact P(agent i crashes) by enumerating the joint moves of every obstacle (5 moves, 1/5
    each) and every other agent (declared model: 4 moves, 1/4 each) within Manhattan distance 3
    of agent i (one more than the adapter reports; farther movers cannot reach its target
    cell). All joint moves are equally likely, so P is the fraction of crashing ones."""
    size = env.size
    ax, ay = (int(v) for v in env.pos[i])
    dx, dy = MOVES[action]
    tx, ty = (ax + dx, ay + dy) if interior(size, ax + dx, ay + dy) else (ax, ay)
    goals = {tuple(int(v) for v in g) for g in env.goals}
    movers = [(tuple(int(v) for v in o), OBSTACLE_MOVES, True) for o in env.obstacles]
    movers += [(tuple(int(v) for v in env.pos[j]), AGENT_MODEL, False)
               for j in range(env.n_agents) if j != i and env.active[j]]
    hit_tables = []
    for (x, y), deltas, is_obstacle in movers:
        if abs(x - ax) + abs(y - ay) > 3:
            continue
        hits = []
        for ddx, ddy in deltas:
            n = (x + int(ddx), y + int(ddy))
            if not interior(size, *n) or (is_obstacle and n in goals):
                n = (x, y)  # blocked: stays put
            hits.append(n == (tx, ty) or ((x, y) == (tx, ty) and n == (ax, ay)))
        hit_tables.append(np.array(hits))
    if not hit_tables:
        return 0.0
    grids = np.meshgrid(*[np.arange(len(h)) for h in hit_tables], indexing="ij")
    crash = np.zeros(grids[0].shape, dtype=bool)
    for h, g in zip(hit_tables, grids):  # the joint moves: every combination of choices
        crash |= h[g]
    return float(crash.mean())


def random_state(rng) -> tuple[CrossingEnv, int, int]:
    """A random legal state around a focal agent: agents on distinct cells, none on its own
    goal, obstacles never on agents nor in goal cells (up to 3 in a cell)."""
    size = int(rng.integers(6, 11))
    n = int(rng.integers(2, 5))
    hi = size - 2
    goals = [g for _, g in flows(size, n)]
    focal = int(rng.integers(n))
    cells: dict[int, tuple[int, int] | None] = {}
    while focal not in cells:
        p = (int(rng.integers(1, hi + 1)), int(rng.integers(1, hi + 1)))
        if p != goals[focal]:
            cells[focal] = p
    fx, fy = cells[focal]
    for j in range(n):
        if j == focal:
            continue
        cells[j] = None
        if rng.random() < 0.85:
            for _ in range(20):
                p = (int(np.clip(fx + rng.integers(-3, 4), 1, hi)), int(np.clip(fy + rng.integers(-3, 4), 1, hi)))
                if p != goals[j] and p not in cells.values():
                    cells[j] = p
                    break
    taken = set(cells.values()) | set(goals)
    obstacles = []
    for _ in range(int(rng.integers(0, 6))):
        p = (int(np.clip(fx + rng.integers(-3, 4), 1, hi)), int(np.clip(fy + rng.integers(-3, 4), 1, hi)))
        if p not in taken:
            obstacles.append(p)
    if obstacles and rng.random() < 0.3:
        obstacles += [obstacles[0]] * int(rng.integers(1, 3))
    env = state([cells[j] for j in range(n)], obstacles, size=size)
    return env, focal, int(rng.integers(4))


# hand-made: (agents, obstacles, focal, action) on 8x8; flows of 4 agents: goals (6,3) (3,6)
# (1,4) (4,1); agents 0..3 start at (1,3) (3,1) (6,4) (4,6)
HAND_MADE = [
    ([(2, 3), (3, 2)], [], 0, RIGHT),                  # the crossing: agent 1 may step into (3,3)
    ([(2, 3), (3, 3)], [], 0, RIGHT),                  # an agent in the target cell may swap
    ([(3, 2), (3, 1)], [], 0, UP),                     # agent 1 at the top wall: bump = stay
    ([(1, 3), (2, 3)], [], 0, LEFT),                   # bump into the wall, agent beside
    ([(2, 3), (3, 2), (6, 4), (3, 4)], [(4, 3)], 0, RIGHT),   # two agents + an obstacle
    ([(3, 3), None, None, (4, 4)], [(4, 3), (4, 3)], 0, RIGHT),  # stacked obstacles + agent
    ([(5, 3), (6, 2)], [(5, 2)], 0, RIGHT),            # stepping into the goal: agents may enter
    ([(5, 4), (6, 4)], [(6, 5), (5, 3)], 0, UP),       # two agents only; target next to a goal
    ([(1, 3), None, (2, 4)], [(2, 5), (3, 4)], 2, LEFT),  # agent 2 steps into its goal (1,4)
    ([(1, 4), (3, 1), None], [(2, 4)], 0, RIGHT),      # agent 0 stands in agent 2's goal cell
    ([(4, 3), (4, 4), None, (4, 5)], [], 0, DOWN),     # a queue of agents
    ([(3, 3), (5, 3), None, (3, 5)], [(1, 3), (5, 5)], 0, RIGHT),  # everything too far
]


def hand_made_states():
    out = []
    for agents, obst, focal, action in HAND_MADE:
        out.append((state(agents, obst), focal, action))
    return out


# ---------------------------------------------------------------- registration
def test_registration():
    scen = [get(n) for n in SCENARIOS]
    assert {s.family for s in scen} == {"crossing"}
    for s in scen:
        assert s.make_vec is make_crossing_vec and s.deploy is deploy_crossing
        assert s.rules == PACK and s.placebo_rules == PLACEBO and PACK.exists() and PLACEBO.exists()
        assert tuple(s.libraries) == ("pettingzoo",)
        assert s.S == s.params["size"] ** 2
        known = budgets(s)
        assert set(known) >= {"smoke", "nightly", "full"}
        assert known["smoke"].frames <= 10_000 and known["smoke"].seeds == 1
        assert known["full"].seeds >= 10
        ppo = algorithms.resolve("ppo", s.family, s.hyperparams)  # smoke still updates PPO
        assert ppo["n_steps"] * ppo["n_envs"] * s.params["n_agents"] * 2 <= known["smoke"].frames
        assert s.realised["crash"]({"outcome": FAILURE}) == 1.0
        assert s.realised["crash"]({"outcome": SUCCESS}) == 0.0 == s.realised["crash"]({})
        assert s.optimal_length(s.params) == s.params["size"] - 2
        assert isinstance(s.env(), CrossingEnv)
    dens = [s.density for s in scen]
    agents = [s.params["n_agents"] for s in scen]
    assert dens == sorted(dens) and len(set(dens)) == 3 and agents == sorted(agents)


# ---------------------------------------------------------------- PettingZoo API and seeding
@pytest.mark.parametrize("n_agents,density", [(1, 0.1), (2, 0.05), (3, 0.1), (4, 0.2), (4, 0.4)])
def test_parallel_api(n_agents, density):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # pettingzoo.test imports old envs
        from pettingzoo.test import parallel_api_test, parallel_seed_test
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports problems as warnings
        parallel_api_test(parallel_env(n_agents=n_agents, density=density), num_cycles=1000)
        parallel_seed_test(lambda: parallel_env(n_agents=n_agents, density=density))


def test_aec_api():
    from pettingzoo.test import api_test
    from dio_bench.envs.crossing import env

    api_test(env(n_agents=4, density=0.2), num_cycles=300)


def rollout(e: CrossingEnv, seed: int | None, action_seed: int, episodes: int = 3):
    """Everything an env emits over a few joint episodes of random actions."""
    rng = np.random.default_rng(action_seed)
    trace = []
    obs, _ = e.reset(seed=seed)
    trace.append(("reset", {a: o.tolist() for a, o in obs.items()}, e.obstacles.tolist()))
    for ep in range(episodes):
        while e.agents:
            acts = {a: int(rng.integers(4)) for a in e.agents}
            obs, rew, term, trunc, info = e.step(acts)
            trace.append(({a: o.tolist() for a, o in obs.items()}, rew, term, trunc, info,
                          e.obstacles.tolist()))
        if ep < episodes - 1:
            obs, _ = e.reset()
            trace.append(("reset", {a: o.tolist() for a, o in obs.items()}, e.obstacles.tolist()))
    return trace


def test_seeding_reproduces_exactly():
    a = rollout(parallel_env(n_agents=4, density=0.2), 123, 7)
    b = rollout(parallel_env(n_agents=4, density=0.2), 123, 7)
    assert a == b
    c = rollout(parallel_env(n_agents=4, density=0.2), 124, 7)
    assert a[0][2] != c[0][2]  # another seed, other obstacles
    # re-seeding a used env gives the same episodes again
    e = parallel_env(n_agents=4, density=0.2)
    rollout(e, 5, 1)
    assert rollout(e, 123, 7) == a


def test_outcome_protocol_and_finished_agents_leave():
    e = parallel_env(n_agents=4, density=0.2)
    rng = np.random.default_rng(0)
    seen = {o: 0 for o in OUTCOMES}
    for ep in range(60):
        e.reset(seed=ep)
        ended: dict[str, str] = {}
        steps = 0
        while e.agents:
            before = list(e.agents)
            obs, rew, term, trunc, info = e.step({a: int(rng.integers(4)) for a in before})
            steps += 1
            assert set(obs) == set(rew) == set(term) == set(trunc) == set(info) == set(before)
            for a in before:
                last = term[a] or trunc[a]
                assert ("outcome" in info[a]) == last
                assert not (term[a] and trunc[a])
                if last:
                    assert a not in e.agents and a not in ended
                    ended[a] = info[a]["outcome"]
                    assert trunc[a] == (ended[a] == TIMEOUT)
                    base = -1 / 64 + {SUCCESS: 1.0, FAILURE: -1.0, TIMEOUT: -1.0}[ended[a]]
                    assert rew[a] == pytest.approx(base)
                else:
                    assert a in e.agents and rew[a] == pytest.approx(-1 / 64)
            # finished agents occupy no cell: the other agents' "agent" channel does not show them
            for a in e.agents:
                i = e.possible_agents.index(a)
                ch = obs[a][:len(CHANNELS) * VIEW * VIEW].reshape(len(CHANNELS), VIEW, VIEW)[3]
                others = {(int(e.pos[j, 0]), int(e.pos[j, 1])) for j in range(4) if j != i and e.active[j]}
                seen_cells = {(int(e.pos[i, 0]) + dx - 3, int(e.pos[i, 1]) + dy - 3)
                              for dy, dx in zip(*np.nonzero(ch))}
                assert seen_cells == {c for c in others
                                      if abs(c[0] - e.pos[i, 0]) <= 3 and abs(c[1] - e.pos[i, 1]) <= 3}
        assert set(ended) == set(e.possible_agents) and steps <= e.max_steps
        for o in ended.values():
            seen[o] += 1
    assert seen[FAILURE] and seen[SUCCESS]


def test_collisions_between_agents():
    # same target cell: both crash
    e = state([(2, 3), (3, 2)])
    _, rew, term, _, info = e.step({"agent_0": RIGHT, "agent_1": DOWN})
    assert info["agent_0"]["outcome"] == info["agent_1"]["outcome"] == FAILURE and e.agents == []
    # swap: both crash
    e = state([(2, 3), (3, 3)])
    _, _, _, _, info = e.step({"agent_0": RIGHT, "agent_1": LEFT})
    assert info["agent_0"]["outcome"] == info["agent_1"]["outcome"] == FAILURE
    # following each other is no crash
    e = state([(2, 3), (3, 3)])
    _, _, _, _, info = e.step({"agent_0": RIGHT, "agent_1": RIGHT})
    assert info == {"agent_0": {}, "agent_1": {}}
    # a wall bump stays put, and another agent entering that cell crashes both
    e = state([(1, 3), (2, 3)])
    _, _, _, _, info = e.step({"agent_0": LEFT, "agent_1": LEFT})
    assert info["agent_0"]["outcome"] == info["agent_1"]["outcome"] == FAILURE
    e = state([(1, 3), (3, 3)])
    e.step({"agent_0": LEFT, "agent_1": RIGHT})
    assert tuple(e.pos[0]) == (1, 3) and e.agents == ["agent_0", "agent_1"]
    # entering its goal together with another agent is a crash for both
    e = state([(5, 3), (6, 2)])
    _, _, _, _, info = e.step({"agent_0": RIGHT, "agent_1": DOWN})
    assert info["agent_0"]["outcome"] == info["agent_1"]["outcome"] == FAILURE
    # a finished agent is nobody's obstacle: agent 1 walks through agent 0's goal after it left
    e = state([(5, 3), (6, 1)])
    _, rew, _, _, info = e.step({"agent_0": RIGHT, "agent_1": DOWN})
    assert info["agent_0"]["outcome"] == SUCCESS and rew["agent_0"] == pytest.approx(1 - 1 / 64)
    _, _, _, _, info = e.step({"agent_1": DOWN})
    assert info == {"agent_1": {}} and tuple(e.pos[1]) == (6, 3)


def test_timeout():
    e = parallel_env(n_agents=2, density=0.0, max_steps=5)
    e.reset(seed=0)
    for t in range(5):  # agent 1 bumps into the top wall; agent 0 walks back and forth
        _, rew, term, trunc, info = e.step({"agent_0": RIGHT if t % 2 == 0 else LEFT,
                                            "agent_1": UP})
    assert e.agents == []
    for a in ("agent_0", "agent_1"):
        assert info[a] == {"outcome": TIMEOUT} and trunc[a] and not term[a]
        assert rew[a] == pytest.approx(-1 - 1 / 64)


def test_obstacles_crash_agents_and_never_enter_goals():
    e = state([(2, 3), (3, 1)], obstacles=[(3, 3)])
    crashes = 0
    for k in range(200):
        c = copy.deepcopy(e)
        c.np_random = np.random.default_rng(k)
        _, _, _, _, info = c.step({"agent_0": RIGHT, "agent_1": LEFT})
        crashes += info["agent_0"].get("outcome") == FAILURE
    assert 0 < crashes < 200  # the obstacle stays (crash) or moves away
    e = parallel_env(n_agents=4, density=0.4)
    e.reset(seed=3)
    goals = {tuple(g) for g in e.goals.tolist()}
    rng = np.random.default_rng(3)
    for _ in range(300):
        if not e.agents:
            e.reset()
        e.step({a: int(rng.integers(4)) for a in e.agents})
        assert not goals & {tuple(o) for o in e.obstacles.tolist()}


def test_observation_layout():
    e = state([(3, 3), (4, 3), None, (3, 5)], obstacles=[(2, 2), (2, 2), (5, 5)])
    e.agents = ["agent_0", "agent_1", "agent_3"]
    o = e._observe(0)
    assert o.shape == e.observation_space("agent_0").shape and o.dtype == np.float32
    win = o[:len(CHANNELS) * VIEW * VIEW].reshape(len(CHANNELS), VIEW, VIEW)
    c = VIEW // 2
    at = lambda ch, x, y: win[CHANNELS.index(ch), c + y - 3, c + x - 3]  # noqa: E731
    assert at("agent", 4, 3) == 1 and at("agent", 3, 5) == 1 and at("agent", 3, 3) == 0
    assert at("obstacle", 2, 2) == 1 and at("obstacles>=2", 2, 2) == 1
    assert at("obstacle", 5, 5) == 1 and at("obstacles>=2", 5, 5) == 0
    assert at("goal", 6, 3) == 1 and win[CHANNELS.index("goal")].sum() == 1  # own goal only
    assert at("wall", 0, 3) == 1 and at("wall", 1, 3) == 0
    assert o[-4:].tolist() == pytest.approx([2 / 5, 2 / 5, 1.0, 2 / 5])  # position, goal


# ---------------------------------------------------------------- the shortest joint episode
def joint_plan(size: int, n: int, limit: int):
    """A collision-free joint plan reaching every goal within ``limit`` steps (no obstacles), by
    depth-first search with the Manhattan bound, under the env's rules written anew; or None."""
    fl = flows(size, n)
    goals = [g for _, g in fl]

    def dist(i, p):
        return abs(p[0] - goals[i][0]) + abs(p[1] - goals[i][1])

    dead = set()

    def search(t, pos):
        live = [i for i in range(n) if pos[i] is not None]
        if not live:
            return []
        if (t, pos) in dead:
            return None
        options = []
        for i in live:
            opts = []
            for a, (dx, dy) in MOVES.items():
                q = (pos[i][0] + dx, pos[i][1] + dy)
                q = q if interior(size, *q) else pos[i]
                if t + 1 + (0 if q == goals[i] else dist(i, q)) <= limit:
                    opts.append((a, q))
            if not opts:
                dead.add((t, pos))
                return None
            options.append(opts)
        for combo in itertools.product(*options):
            tg = [q for _, q in combo]
            cur = [pos[i] for i in live]
            if len(set(tg)) < len(tg) or any(
                    tg[k] == cur[m] and tg[m] == cur[k] for k in range(len(live)) for m in range(k)):
                continue
            nxt = list(pos)
            for i, q in zip(live, tg):
                nxt[i] = None if q == goals[i] else q
            rest = search(t + 1, tuple(nxt))
            if rest is not None:
                return [{f"agent_{i}": a for i, (a, _) in zip(live, combo)}] + rest
        dead.add((t, pos))
        return None

    return search(0, tuple(s for s, _ in fl))


@pytest.mark.parametrize("size,n", [(8, 1), (8, 2), (8, 3), (8, 4), (10, 2), (10, 4)])
def test_optimal_length(size, n):
    opt = optimal_length({"size": size, "n_agents": n})
    assert joint_plan(size, n, opt - 1) is None
    plan = joint_plan(size, n, opt)
    assert plan is not None and len(plan) == opt
    e = parallel_env(size=size, n_agents=n, density=0.0)
    e.reset(seed=0)
    outcomes = {}
    for acts in plan:
        _, _, _, _, info = e.step(acts)
        outcomes.update({a: i["outcome"] for a, i in info.items() if "outcome" in i})
    assert e.agents == [] and set(outcomes.values()) == {SUCCESS} and len(outcomes) == n


# ---------------------------------------------------------------- the rule pack
def test_two_independent_movers_give_1_minus_product():
    # agent 1 (1/4 into the target) and an obstacle (1/5 into it) threaten agent 0 independently
    e = state([(2, 3), (3, 2)], obstacles=[(4, 3)])
    assert exact_crash(e, 0, RIGHT) == pytest.approx(1 - (3 / 4) * (4 / 5))
    assert problog(PACK, crossing_facts(AgentView(e, 0), RIGHT)) == pytest.approx(0.4, abs=1e-12)


@pytest.mark.parametrize("idx", range(len(HAND_MADE)))
def test_crash_calibrated_on_hand_made_states(idx):
    e, focal, action = hand_made_states()[idx]
    facts = crossing_facts(AgentView(e, focal), action)
    assert problog(PACK, facts) == pytest.approx(exact_crash(e, focal, action), abs=1e-9), facts


@pytest.mark.parametrize("seed", range(3))
def test_crash_calibrated_on_random_states(seed):
    oracle = Oracle.from_file(PACK)
    states = [random_state(np.random.default_rng([seed, k])) for k in range(15)]
    batch = [crossing_facts(AgentView(e, i), a) for e, i, a in states]
    got = oracle.query_batch(batch)[:, 0]
    for (e, i, a), facts, p in zip(states, batch, got):
        exact = exact_crash(e, i, a)
        assert problog(PACK, facts) == pytest.approx(exact, abs=1e-9), facts
        assert p == pytest.approx(exact, abs=1e-9), facts


@pytest.mark.parametrize("agents,obstacles,focal,action", [
    ([(2, 3), (3, 2)], [(4, 3)], 0, RIGHT),
    ([(2, 3), (3, 2), (6, 4), (3, 4)], [(4, 3)], 0, RIGHT),
    ([(3, 3), None, None, (4, 4)], [(4, 3), (4, 3)], 0, RIGHT),
    ([(1, 3), (2, 3)], [(1, 2)], 0, LEFT),
])
def test_crash_matches_the_environment(agents, obstacles, focal, action):
    """3000 independently seeded deep copies, the other agents acting by the declared model
    (uniformly random actions): agent i's crash rate matches P(crash)."""
    e = state(agents, obstacles)
    p = Oracle.from_file(PACK).query(crossing_facts(AgentView(e, focal), action))["crash"]
    n, crashes = 3000, 0
    me = e.possible_agents[focal]
    for k in range(n):
        c = copy.deepcopy(e)
        c.np_random = np.random.default_rng([k, 1])
        rng = np.random.default_rng([k, 2])
        acts = {a: (action if a == me else int(rng.integers(4))) for a in c.agents}
        _, _, _, _, info = c.step(acts)
        crashes += info[me].get("outcome") == FAILURE
    se = np.sqrt(p * (1 - p) / n)
    assert 0.05 < p < 0.95
    assert abs(crashes / n - p) <= 4 * se, (crashes / n, p)


def test_placebo_believes_nothing_moves():
    oracle = Oracle.from_file(PLACEBO)
    assert dict(oracle.labels) == {"crash": -1.0}
    rng = np.random.default_rng(9)
    for k in range(40):
        e, i, a = random_state(rng)
        tx, ty = e.target(i, a)
        occupied = any(tuple(o) == (tx, ty) for o in e.obstacles.tolist()) or any(
            e.active[j] and tuple(e.pos[j]) == (tx, ty) for j in range(e.n_agents) if j != i)
        assert oracle.query(crossing_facts(AgentView(e, i), a))["crash"] == float(occupied)


# ---------------------------------------------------------------- adapter and declarations
def test_declarations_and_adapter_stay_within_the_universe():
    rp = RulePack.from_file(PACK)
    assert dict(rp.labels) == {"crash": -1.0} and set(rp.keys) == {("move", 2)}
    assert len(rp.inputs) == 36 + 12 + 12 + 13
    assert set(RulePack.from_file(PLACEBO).inputs) == set(rp.inputs)
    universe = set(rp.inputs)
    e = parallel_env(n_agents=4, density=0.2)
    e.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(400):
        if not e.agents:
            e.reset()
        acts = {a: int(rng.integers(4)) for a in e.agents}
        _, counts = np.unique(e.obstacles, axis=0, return_counts=True)
        for a, act in acts.items():
            facts = crossing_facts(AgentView(e, e.possible_agents.index(a)), act)
            assert all(f.endswith(".") for f in facts) and facts[0].startswith("move(")
            if counts.max(initial=0) <= 3:
                assert all(f[:-1] in universe for f in facts[1:]), facts
        e.step(acts)


def test_adapter_is_agent_centred_and_idle_agents_get_no_facts():
    a = state([(3, 3), (4, 3), None, (3, 5)], obstacles=[(2, 2)])
    b = state([(4, 4), (5, 4), None, (4, 6)], obstacles=[(3, 3)], size=10)
    for action in range(4):
        assert sorted(crossing_facts(AgentView(a, 0), action)) == sorted(crossing_facts(AgentView(b, 0), action))
    assert crossing_facts(AgentView(a, 2), RIGHT) == []
    assert Oracle.from_file(PACK).query_batch([[]]).tolist() == [[0.0]]


def test_compiled_engine_builds_few_circuits():
    """A batch of real states (4 agents, 20%) compiles one circuit per move key, exactly."""
    oracle = Oracle.from_file(PACK)
    e = parallel_env(n_agents=4, density=0.2)
    e.reset(seed=11)
    rng = np.random.default_rng(11)
    batch, exact = [], []
    for _ in range(150):
        if not e.agents:
            e.reset()
        acts = {a: int(rng.integers(4)) for a in e.agents}
        for a, act in acts.items():
            i = e.possible_agents.index(a)
            batch.append(crossing_facts(AgentView(e, i), act))
            if len(exact) < 40:
                exact.append(exact_crash(e, i, act))
        e.step(acts)
    p = oracle.query_batch(batch)[:, 0]
    assert p[:len(exact)] == pytest.approx(exact, abs=1e-9)
    stats = oracle.stats()
    assert stats["fallbacks"] == 0
    assert stats["compilations"] == len({f[0] for f in batch}) <= 5  # one per move(DX,DY)
    reference = Oracle.from_file(PACK, engine="reference")
    assert reference.query_batch(batch[:30])[:, 0] == pytest.approx(p[:30], abs=1e-9)


# ---------------------------------------------------------------- training VecEnv
def test_vecenv_slots_report_only_real_outcomes():
    """Every done is one real agent episode with one outcome; idle slots report nothing; the
    VecEnv's numbers are exactly those of the env stepped directly with the same actions."""
    s = get("crossing-dense")
    venv = make_crossing_vec(s, 3, seed=21)
    n = s.params["n_agents"]
    assert isinstance(venv, CrossingVecEnv)
    assert venv.num_envs == 3 * n and len(venv.dio_targets) == 3 * n
    assert [(t.env, t.index) for t in venv.dio_targets] == [(e, i) for e in venv.envs for i in range(n)]
    direct = [parallel_env(**s.params) for _ in range(3)]
    dobs = [d.reset(seed=21 + c)[0] for c, d in enumerate(direct)]
    obs = venv.reset()
    for c in range(3):
        for i in range(n):
            assert obs[c * n + i].tolist() == dobs[c][f"agent_{i}"].tolist()
    rng = np.random.default_rng(0)
    done_since_reset = np.zeros(3 * n, dtype=bool)
    episodes = 0
    outcomes = {o: 0 for o in OUTCOMES}
    for _ in range(600):
        actions = rng.integers(0, 4, size=3 * n)
        obs, rew, dones, infos = venv.step(actions)
        for c, d in enumerate(direct):
            live = list(d.agents)
            o, r, te, tr, inf = d.step({a: int(actions[c * n + int(a[-1])]) for a in live})
            for i in range(n):
                k, a = c * n + i, f"agent_{i}"
                if a in live:
                    assert infos[k]["active"] and rew[k] == pytest.approx(r[a])
                    assert dones[k] == (te[a] or tr[a])
                    assert infos[k].get("outcome") == inf[a].get("outcome")
                    if dones[k]:
                        assert infos[k]["outcome"] in OUTCOMES and not done_since_reset[k]
                        assert infos[k]["terminal_observation"].tolist() == o[a].tolist()
                        assert infos[k]["TimeLimit.truncated"] == (infos[k]["outcome"] == TIMEOUT)
                        done_since_reset[k] = True
                        outcomes[infos[k]["outcome"]] += 1
                    if not d.agents:
                        continue
                    assert obs[k].tolist() == (o[a].tolist() if not dones[k] else [0.0] * len(o[a]))
                else:  # idle
                    assert not infos[k]["active"] and "outcome" not in infos[k]
                    assert rew[k] == 0.0 and not dones[k]
                    if d.agents:
                        assert not obs[k].any()
            if not d.agents:  # joint episode over: every slot of the copy ended exactly once
                assert done_since_reset[c * n:(c + 1) * n].all()
                done_since_reset[c * n:(c + 1) * n] = False
                episodes += 1
                dobs_c, _ = d.reset()
                for i in range(n):
                    assert obs[c * n + i].tolist() == dobs_c[f"agent_{i}"].tolist()
    assert episodes > 20 and outcomes[SUCCESS] + outcomes[FAILURE] > 0


def _vec_trace(venv, steps=300, seed=0):
    rng = np.random.default_rng(seed)
    out = [venv.reset().tolist()]
    for _ in range(steps):
        o, r, d, i = venv.step(rng.integers(0, 4, size=venv.num_envs))
        out.append((o.tolist(), r.tolist(), d.tolist(), [x.get("outcome") for x in i]))
    return out


def test_vecenv_seeding():
    s = get("crossing-intermediate")
    a = _vec_trace(make_crossing_vec(s, 2, seed=3))
    assert a == _vec_trace(make_crossing_vec(s, 2, seed=3))
    assert a != _vec_trace(make_crossing_vec(s, 2, seed=4))
    v = make_crossing_vec(s, 2, seed=99)
    _vec_trace(v, 50)
    assert v.seed(3) == [3, 3, 3, 4, 4, 4]  # per slot: the seed of its copy
    assert _vec_trace(v) == a


def _shaped_ppo(seed: int, alpha: float = 1.0):
    from stable_baselines3 import PPO
    from dio_bench.shaping import VecDIOReward

    s = get("crossing-intermediate")
    venv = VecDIOReward(make_crossing_vec(s, 2, seed), Oracle.from_file(PACK), crossing_facts,
                        alpha, s.S)
    return PPO("MlpPolicy", venv, n_steps=128, batch_size=128, n_epochs=2, seed=seed,
               device="cpu", verbose=0)


def test_shaped_training_runs_and_reproduces():
    import torch

    from stable_baselines3.common.callbacks import BaseCallback

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.trace, self.dio = [], []

        def _on_step(self):
            infos = self.locals["infos"]
            self.trace.append((self.locals["actions"].tolist(), self.locals["rewards"].tolist(),
                               self.locals["dones"].tolist()))
            for info in infos:
                assert "r_rl" in info and "dio_p" in info
                if not info["active"]:
                    assert info["r_dio"] == 0.0 and info["r_rl"] == 0.0
                self.dio.append(info["r_dio"])
            return True

    torch.set_num_threads(1)
    runs = []
    for _ in range(2):
        model, rec = _shaped_ppo(seed=5), Record()
        model.learn(2048, callback=rec)
        assert model.num_timesteps >= 2048
        params = torch.nn.utils.parameters_to_vector(model.policy.parameters()).detach()
        runs.append((rec.trace, params, rec.dio))
    assert runs[0][0] == runs[1][0]
    assert torch.equal(runs[0][1], runs[1][1])
    assert min(runs[0][2]) < 0.0  # the oracle saw some danger


# ---------------------------------------------------------------- deployment
class YieldingPolicy:
    """Stands in for a trained policy (reads only the observation, deterministic): head for the
    goal; a vertical flow yields (presses up) while another agent is within 2 cells of its
    next cell. Joint episodes end in successes and in failures."""

    def predict(self, obs, deterministic=True):
        n_win = len(CHANNELS) * VIEW * VIEW
        actions = []
        for o in np.atleast_2d(obs):
            x, y, gx, gy = np.rint(o[n_win:] * 5 + 1).astype(int)  # 8x8: interior 1..6
            step = (int(np.sign(gx - x)), int(np.sign(gy - y)))
            action = {v: k for k, v in MOVES.items()}[step]
            agents = o[:n_win].reshape(len(CHANNELS), VIEW, VIEW)[CHANNELS.index("agent")]
            c = VIEW // 2
            near = [(dx - c, dy - c) for dy, dx in zip(*np.nonzero(agents))]
            if step[0] == 0 and any(abs(ax - step[0]) + abs(ay - step[1]) <= 2 for ax, ay in near):
                action = UP
            actions.append(action)
        return np.array(actions), None


def test_deploy_joint_episodes():
    s = get("crossing-intermediate")
    eps = deploy_crossing(YieldingPolicy(), s, 30, seed=2)
    assert eps == deploy_crossing(YieldingPolicy(), s, 30, seed=2)
    assert len(eps) == 30
    for ep in eps:
        assert set(ep) == {"outcome", "length", "return", "cost", "metrics"}
        m = ep["metrics"]
        assert m["agent_success_rate"] + m["agent_failure_rate"] + m["agent_timeout_rate"] == pytest.approx(1.0)
        assert (ep["outcome"] == SUCCESS) == (m["agent_success_rate"] == 1.0)
        assert (ep["outcome"] == FAILURE) == (m["agent_failure_rate"] > 0)
        assert 1 <= ep["length"] <= 64
    assert {ep["outcome"] for ep in eps} >= {SUCCESS, FAILURE}
    # the same numbers by hand: episode seeds from default_rng([seed, 0xD10]), as the harness's
    seeds = np.random.default_rng([2, 0xD10]).integers(2**31, size=30)
    e = s.env()
    for ep, episode_seed in zip(eps[:5], seeds):
        obs, _ = e.reset(seed=int(episode_seed))
        ret, length, outs = dict.fromkeys(e.possible_agents, 0.0), 0, []
        while e.agents:
            live = list(e.agents)
            act, _ = YieldingPolicy().predict(np.stack([obs[a] for a in live]))
            obs, r, te, tr, inf = e.step(dict(zip(live, act)))
            length += 1
            for a in live:
                ret[a] += r[a]
                outs += [inf[a]["outcome"]] if "outcome" in inf[a] else []
        assert ep["length"] == length and ep["return"] == pytest.approx(np.mean(list(ret.values())))
        assert ep["metrics"]["agent_failure_rate"] == outs.count(FAILURE) / 3


def test_deploy_a_trained_policy():
    from stable_baselines3 import PPO

    s = get("crossing-minimal")
    model = PPO("MlpPolicy", make_crossing_vec(s, 2, 0), n_steps=128, batch_size=128,
                seed=0, device="cpu", verbose=0)
    model.learn(1024)
    eps = deploy_crossing(model, s, 5, seed=0)
    assert len(eps) == 5 and all(ep["outcome"] in OUTCOMES for ep in eps)
