"""Calibration of the gridworld rule packs against the environment they model.

For a state s_t and action a_t, P(crash) computed by ProbLog from ``rules/dynamic_obstacles.pl``
and the adapter's facts must equal the exact probability that the environment's next step ends in
a crash. Checked two ways: against an exact enumeration of the obstacles' joint moves written
here independently of the env and of the rules, and against the crash frequency of stepping many
independently seeded deep copies of the env from that state.

ProbLog is called directly (a full rebuild per state: the reference semantics, independent of
any compiled engine); a cross-check against ``dio_bench.Oracle`` runs when that is available.
"""

from __future__ import annotations

import functools
import itertools
import re
from pathlib import Path

import numpy as np

from dio_bench.oracle.rulepack import RulePack
import pytest
from problog import get_evaluatable
from problog.program import PrologString

from dio_bench.envs.gridworld import GridworldEnv, gridworld_facts
from dio_bench import check
from dio_bench.scenarios import FAILURE, outcome_is, rule_pack

RIGHT, UP, DOWN, LEFT = 0, 1, 2, 3
AGENT_MOVES = {RIGHT: (1, 0), UP: (0, -1), DOWN: (0, 1), LEFT: (-1, 0)}
OBSTACLE_MOVES = np.array([(0, 0), (0, -1), (0, 1), (-1, 0), (1, 0)])  # 1/5 each
CRASH_PACK = rule_pack("dynamic_obstacles.pl")
PROGRESS_PACK = rule_pack("dynamic_obstacles_progress.pl")
INPUTS = {"obstacle": 3, "blocked": 2, "move": 2, "goal_dir": 2}
# ProbLog raises UnknownClause for a predicate without clauses (e.g. no obstacle this step)
GUARDS = "".join(f"{p}({','.join('_' * n)}) :- fail.\n" for p, n in INPUTS.items())


@functools.cache
def pack_text(pack) -> str:
    """The pack's program: its text, with its ``dio_include`` files expanded (the progress
    pack includes the crash pack)."""
    return RulePack.from_file(pack).text


def problog(pack, facts, queries=("crash",)) -> dict[str, float]:
    text = pack_text(pack) + "\n" + GUARDS + "\n".join(facts) + "\n"
    text += "".join(f"query({q}).\n" for q in queries)
    result = get_evaluatable("sdd").create_from(PrologString(text)).evaluate()
    return {str(k): float(v) for k, v in result.items()}


# ---------------------------------------------------------------- independent references
def interior(size, x, y):
    return 1 <= x <= size - 2 and 1 <= y <= size - 2


def agent_target(env, action):
    ax, ay = env.agent_pos
    dx, dy = AGENT_MOVES[action]
    return (ax + dx, ay + dy) if interior(env.size, ax + dx, ay + dy) else (ax, ay)


def exact_crash(env, action) -> float:
    """Exact P(crash) by enumerating all 5^m joint moves of the obstacles near the agent.

    Obstacles at Manhattan distance >= 4 cannot reach the agent's target cell (distance >= 3) nor
    be in it; we enumerate everything within distance 3, one more than the adapter reports.
    """
    ax, ay = env.agent_pos
    tx, ty = agent_target(env, action)
    o = env.obstacles
    near = o[np.abs(o - (ax, ay)).sum(axis=1) <= 3]
    m = len(near)
    if m == 0:
        return 0.0
    combos = np.array(list(itertools.product(range(5), repeat=m)))  # (5^m, m)
    new = near[None, :, :] + OBSTACLE_MOVES[combos]                  # (5^m, m, 2)
    size, (gx, gy) = env.size, env.goal_pos
    bad = (new < 1).any(-1) | (new > size - 2).any(-1) | ((new[..., 0] == gx) & (new[..., 1] == gy))
    new = np.where(bad[..., None], near[None], new)
    same = (new[..., 0] == tx) & (new[..., 1] == ty)
    swap = (near[None, :, 0] == tx) & (near[None, :, 1] == ty) & (new[..., 0] == ax) & (new[..., 1] == ay)
    crash = (same | swap).any(axis=1)
    return float(crash.sum()) / 5**m


def exact_progress(env, action) -> float:
    (ax, ay), (tx, ty), (gx, gy) = env.agent_pos, agent_target(env, action), env.goal_pos
    return float(abs(gx - tx) + abs(gy - ty) < abs(gx - ax) + abs(gy - ay))


def state(agent, obstacles, size=8) -> GridworldEnv:
    env = GridworldEnv(size=size, density=0.0)
    env.reset(seed=0)
    env.agent_pos = tuple(agent)
    env.obstacles = np.array(obstacles, dtype=np.int64).reshape(-1, 2)
    return env


def random_state(rng) -> tuple[GridworldEnv, int]:
    size = int(rng.integers(5, 11))
    hi = size - 2
    while True:
        agent = (int(rng.integers(1, hi + 1)), int(rng.integers(1, hi + 1)))
        if agent != (hi, hi):
            break
    obstacles = []
    for _ in range(int(rng.integers(0, 7))):
        x = int(np.clip(agent[0] + rng.integers(-3, 4), 1, hi))
        y = int(np.clip(agent[1] + rng.integers(-3, 4), 1, hi))
        if (x, y) not in (agent, (hi, hi)):
            obstacles.append((x, y))
    if obstacles and rng.random() < 0.3:  # stack some obstacles into one cell
        obstacles += [obstacles[0]] * int(rng.integers(1, 3))
    return state(agent, obstacles, size), int(rng.integers(4))


# hand-made clusters: (agent, obstacles, action[, size]) on an 8x8 grid (goal at (6,6))
HAND_MADE = [
    ((3, 3), [(4, 3), (4, 3)], RIGHT),                      # two obstacles in the target cell
    ((3, 3), [(4, 3), (4, 3), (4, 3)], RIGHT),              # three (K = 3)
    ((3, 3), [(4, 3)] * 4 + [(5, 3)], RIGHT),               # four: beyond the dio_input universe
    ((3, 3), [(5, 3), (4, 2), (4, 4), (4, 3)], RIGHT),      # surrounded target cell
    ((3, 3), [(5, 3), (5, 3), (4, 2)], RIGHT),              # two threats in one cell + one more
    ((2, 1), [(1, 2), (1, 1)], LEFT),                       # target in the corner, walls around
    ((1, 1), [(2, 1), (1, 2), (1, 2)], UP),                 # bump into a wall, threats adjacent
    ((1, 3), [(2, 3), (1, 2), (1, 4), (1, 5)], LEFT),       # bump, obstacles along the wall
    ((6, 4), [(6, 5), (5, 5)], DOWN),                       # target next to wall and goal
    ((5, 5), [(6, 5), (5, 6), (6, 4)], DOWN),               # obstacles pinned by the goal
    ((5, 6), [(6, 5), (4, 6), (5, 5)], RIGHT),              # stepping into the goal: never a crash
    ((3, 3), [(1, 3), (3, 5), (5, 5)], RIGHT),              # obstacles too far to matter
    ((3, 3), [(2, 3), (3, 2)], RIGHT),                      # obstacles behind the agent
    ((3, 3), [(4, 4), (4, 2), (2, 4)], RIGHT),              # two diagonal threats: 1 - 0.8^2
]


def hand_made_states():
    return [(state(a, o), act) for a, o, act in HAND_MADE]


def random_states(n, seed):
    rng = np.random.default_rng(seed)
    return [random_state(rng) for _ in range(n)]


# ---------------------------------------------------------------- the rule packs
def test_two_diagonal_threats_give_036_not_040():
    env = state((3, 3), [(4, 4), (4, 2)])
    assert exact_crash(env, UP) == pytest.approx(0.2)  # only (4,2) can reach (3,2)
    p = problog(CRASH_PACK, gridworld_facts(env, RIGHT))["crash"]
    assert p == pytest.approx(1 - 0.8**2, abs=1e-12)


@pytest.mark.parametrize("idx", range(len(HAND_MADE)))
def test_crash_calibrated_on_hand_made_states(idx):
    env, action = hand_made_states()[idx]
    p = problog(CRASH_PACK, gridworld_facts(env, action))["crash"]
    assert p == pytest.approx(exact_crash(env, action), abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_crash_calibrated_on_random_states(seed):
    for env, action in random_states(20, seed):
        facts = gridworld_facts(env, action)
        p = problog(CRASH_PACK, facts)["crash"]
        assert p == pytest.approx(exact_crash(env, action), abs=1e-9), (env.agent_pos, facts)


@pytest.mark.parametrize("seed", range(2))
def test_progress_pack_labels(seed):
    for env, action in random_states(15, 100 + seed) + hand_made_states()[:6]:
        facts = gridworld_facts(env, action)
        got = problog(PROGRESS_PACK, facts, ("crash", "progress"))
        assert got["crash"] == pytest.approx(exact_crash(env, action), abs=1e-9)
        assert got["progress"] == pytest.approx(exact_progress(env, action), abs=1e-12)


@pytest.mark.parametrize("agent,obstacles,action", [
    ((3, 3), [(4, 3), (5, 3), (4, 4)], RIGHT),
    ((3, 3), [(4, 3), (4, 3)], RIGHT),
    ((1, 1), [(2, 1), (1, 2), (1, 2)], UP),
    ((6, 4), [(6, 5), (5, 5)], DOWN),
    ((3, 3), [(4, 4), (4, 2), (2, 2)], RIGHT),
])
def test_crash_matches_the_environment(agent, obstacles, action):
    """Step 3000 independently seeded deep copies of the env; the crash rate matches P(crash)."""
    env = state(agent, obstacles)
    p = problog(CRASH_PACK, gridworld_facts(env, action))["crash"]
    n = 3000
    freq = check.stepped_frequency(env, action, outcome_is(FAILURE), n)
    se = max(np.sqrt(p * (1 - p) / n), 1e-12)
    assert 0.05 < p < 0.95  # informative states
    assert abs(freq - p) <= 4 * se, (freq, p)


# ---------------------------------------------------------------- vocabulary and declarations
def declared(pack) -> tuple[set[str], dict[str, int], set[tuple[str, int]]]:
    rp = RulePack.from_file(pack)
    return set(rp.inputs), {k: int(v) for k, v in rp.labels.items()}, set(rp.keys)


def test_declarations():
    u1, l1, k1 = declared(CRASH_PACK)
    u2, l2, k2 = declared(PROGRESS_PACK)
    assert l1 == {"crash": -1}
    assert l2 == {"crash": -1, "progress": 1}
    assert u1 == u2 and k1 == k2 == {("move", 2), ("goal_dir", 2)}
    assert len(u1) == 36 + 12  # re-weightable: obstacles and blocked cells
    assert {re.match(r"\w+", a).group() for a in u1} | {n for n, _ in k1} == set(INPUTS)


def test_adapter_stays_within_the_universe():
    universe, _, keys = declared(CRASH_PACK)
    key_names = {name for name, _ in keys}
    rng = np.random.default_rng(1)
    for density in (0.05, 0.1, 0.2, 0.4):
        env = GridworldEnv(size=8, density=density)
        env.reset(seed=int(rng.integers(1 << 30)))
        for _ in range(200):
            a = int(rng.integers(4))
            facts = gridworld_facts(env, a)
            assert all(f.endswith(".") for f in facts)
            _, counts = np.unique(env.obstacles, axis=0, return_counts=True)
            if counts.max(initial=0) <= 3:
                assert all(f[:-1] in universe or re.match(r"\w+", f).group() in key_names
                           for f in facts), facts
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()


def test_adapter_is_agent_centred():
    a = state((3, 3), [(4, 3), (3, 5), (2, 2), (2, 2)])
    b = state((5, 4), [(6, 4), (5, 6), (4, 3), (4, 3)], size=10)
    for action in range(4):
        assert sorted(gridworld_facts(a, action)) == sorted(gridworld_facts(b, action))
    # near a wall, the blocked cells travel with the agent too
    a = state((1, 3), [(2, 3)])
    b = state((1, 5), [(2, 5)], size=10)
    for action in range(4):
        facts = gridworld_facts(a, action)
        assert sorted(facts) == sorted(gridworld_facts(b, action))
        assert any(f.startswith("blocked(") for f in facts) == (action != RIGHT)


def test_progress_pack_includes_the_crash_pack():
    """The progress pack includes the crash pack (no copy that could drift apart)."""
    progress, crash = RulePack.from_file(PROGRESS_PACK), RulePack.from_file(CRASH_PACK)
    assert [Path(p).name for p in progress.includes] == ["dynamic_obstacles.pl"]
    assert crash.text in progress.text


# ---------------------------------------------------------------- the library's oracle, if ready
def test_oracle_agrees_with_problog():
    try:
        from dio_bench import Oracle

        oracle = Oracle.from_file(PROGRESS_PACK)
    except (ImportError, AttributeError, NotImplementedError) as exc:
        pytest.skip(f"dio_bench.Oracle.from_file not available yet ({exc!r})")
    assert dict(oracle.labels) == {"crash": -1, "progress": 1}
    for env, action in random_states(15, 7) + hand_made_states():
        facts = gridworld_facts(env, action)
        got = oracle.query(facts)
        assert got["crash"] == pytest.approx(exact_crash(env, action), abs=1e-9)
        assert got["progress"] == pytest.approx(exact_progress(env, action), abs=1e-9)
