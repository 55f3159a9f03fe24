"""The dynamic-obstacles gridworld: dynamics, outcomes, rewards, seeding, gymnasium conformance."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from minigrid.core.world_object import Ball

from dio_bench.envs.gridworld import GridworldEnv, gridworld_facts
from dio_bench.experiments import budgets
from dio_bench.scenarios import FAILURE, OUTCOMES, SUCCESS, TIMEOUT

RIGHT, UP, DOWN, LEFT = 0, 1, 2, 3
#: obstacle choice indices used by the env: stay, up, down, left, right
STAY, O_UP, O_DOWN, O_LEFT, O_RIGHT = range(5)


class FixedChoices:
    """Stands in for ``env.np_random``: obstacles make the given choices (in obstacle order)."""

    def __init__(self, choices):
        self.choices = np.asarray(choices, dtype=np.int64)

    def integers(self, low, high, size=None):
        assert (low, high) == (0, 5) and size == len(self.choices)
        return self.choices.copy()


def make(size=8, density=0.0, **kw) -> GridworldEnv:
    env = GridworldEnv(size=size, density=density, **kw)
    env.reset(seed=0)
    return env


def place(env, agent, obstacles, choices=None):
    env.agent_pos = tuple(agent)
    env.obstacles = np.array(obstacles, dtype=np.int64).reshape(-1, 2)
    if choices is not None:
        env.np_random = FixedChoices(choices)


def cost(env):
    return 1.0 / env.size**2


# ---------------------------------------------------------------- layout
def test_layout_start_goal_and_spaces():
    env = make(8, 0.1)
    assert env.agent_pos == (1, 1)
    assert env.goal_pos == (6, 6)
    assert env.grid.get(6, 6).type == "goal"
    assert env.action_space == gym.spaces.Discrete(4)
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)


@pytest.mark.parametrize("size,density", [(8, 0.1), (8, 0.05), (16, 0.5), (6, 1.0), (100, 0.1)])
def test_obstacle_count_uncapped_and_placement(size, density):
    env = GridworldEnv(size=size, density=density)
    env.reset(seed=3)
    interior = (size - 2) ** 2
    assert len(env.obstacles) == round(density * interior)
    o = env.obstacles
    assert ((o >= 1) & (o <= size - 2)).all()
    assert not ((o[:, 0] == 1) & (o[:, 1] == 1)).any(), "no obstacle on the start cell"
    assert not ((o[:, 0] == size - 2) & (o[:, 1] == size - 2)).any(), "no obstacle on the goal"


def test_obstacles_may_share_cells():
    env = GridworldEnv(size=6, density=3.0)  # 48 obstacles in 14 free cells
    env.reset(seed=0)
    assert len(np.unique(env.obstacles, axis=0)) < len(env.obstacles)


# ---------------------------------------------------------------- agent moves
@pytest.mark.parametrize("agent,action,expected", [
    ((1, 1), UP, (1, 1)), ((1, 1), LEFT, (1, 1)), ((6, 3), RIGHT, (6, 3)), ((3, 6), DOWN, (3, 6)),
    ((3, 3), RIGHT, (4, 3)), ((3, 3), UP, (3, 2)), ((3, 3), DOWN, (3, 4)), ((3, 3), LEFT, (2, 3)),
])
def test_agent_moves_and_walls_block_without_crash(agent, action, expected):
    env = make(8)
    place(env, agent, [])
    _, r, term, trunc, info = env.step(action)
    assert env.agent_pos == expected
    assert not term and not trunc and info == {}
    assert r == pytest.approx(-cost(env))
    assert env.agent_dir == {RIGHT: 0, DOWN: 1, LEFT: 2, UP: 3}[action]


# ---------------------------------------------------------------- obstacle moves
def test_obstacles_never_enter_walls_or_goal():
    env = GridworldEnv(size=6, density=2.0)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(300):
        env.agent_pos = (1, 1)  # keep the agent out of the way: we watch the obstacles only
        before = env.obstacles.copy()
        env.step(int(rng.integers(4)))
        o = env.obstacles
        assert ((o >= 1) & (o <= 4)).all()
        assert not ((o[:, 0] == 4) & (o[:, 1] == 4)).any()
        assert (np.abs(o - before).sum(axis=1) <= 1).all()


@pytest.mark.parametrize("start,choice,expected", [
    ((1, 3), O_LEFT, (1, 3)),    # wall on the left: stays
    ((3, 1), O_UP, (3, 1)),      # wall above: stays
    ((6, 5), O_DOWN, (6, 5)),    # the goal (6,6) below: stays
    ((5, 6), O_RIGHT, (5, 6)),   # the goal on the right: stays
    ((3, 3), O_UP, (3, 2)), ((3, 3), O_DOWN, (3, 4)), ((3, 3), O_LEFT, (2, 3)),
    ((3, 3), O_RIGHT, (4, 3)), ((3, 3), STAY, (3, 3)),
])
def test_obstacle_step_semantics(start, choice, expected):
    env = make(8)
    place(env, (1, 6), [start], [choice])
    env.step(UP)
    assert tuple(env.obstacles[0]) == expected


def test_obstacles_in_one_cell_move_independently():
    env = make(8)
    place(env, (1, 6), [(3, 3), (3, 3)], [O_UP, O_RIGHT])
    env.step(UP)
    assert sorted(map(tuple, env.obstacles.tolist())) == [(3, 2), (4, 3)]


# ---------------------------------------------------------------- crashes
@pytest.mark.parametrize("obstacle,choice,crash", [
    ((5, 3), O_LEFT, True),    # obstacle steps into the agent's new cell
    ((4, 2), O_DOWN, True),    # same, from above
    ((4, 3), STAY, True),      # obstacle stays in the agent's target cell
    ((4, 3), O_LEFT, True),    # swap: agent 3->4, obstacle 4->3
    ((4, 3), O_RIGHT, False),  # obstacle leaves the target cell
    ((3, 2), O_DOWN, False),   # obstacle enters the cell the agent leaves
    ((5, 3), STAY, False),
])
def test_crash_same_cell_and_swap(obstacle, choice, crash):
    env = make(8)
    place(env, (3, 3), [obstacle], [choice])
    _, r, term, trunc, info = env.step(RIGHT)
    assert env.agent_pos == (4, 3)
    if crash:
        assert term and not trunc and info["outcome"] == FAILURE
        assert r == pytest.approx(-1.0 - cost(env))
    else:
        assert not term and not trunc and "outcome" not in info
        assert r == pytest.approx(-cost(env))


def test_bumping_a_wall_next_to_an_obstacle_that_steps_in_crashes():
    env = make(8)
    place(env, (1, 3), [(2, 3)], [O_LEFT])
    _, _, term, _, info = env.step(LEFT)  # bumps the wall, stays at (1,3); obstacle steps in
    assert env.agent_pos == (1, 3) and term and info["outcome"] == FAILURE


# ---------------------------------------------------------------- rewards and outcomes
def test_success_reward():
    env = make(8)
    place(env, (5, 6), [(6, 5)], [O_DOWN])  # the obstacle cannot follow into the goal
    _, r, term, trunc, info = env.step(RIGHT)
    assert term and not trunc and info["outcome"] == SUCCESS
    assert r == pytest.approx(1.0 - cost(env))


def test_timeout_reward_and_no_outcome_before_the_end():
    env = GridworldEnv(size=8, density=0.0, max_steps=3)
    env.reset(seed=0)
    for _ in range(2):
        _, r, term, trunc, info = env.step(UP)
        assert r == pytest.approx(-1 / 64) and not term and not trunc and "outcome" not in info
    _, r, term, trunc, info = env.step(UP)
    assert not term and trunc and info["outcome"] == TIMEOUT
    assert r == pytest.approx(-1.0 - 1 / 64)


def test_default_battery_is_n_squared():
    assert GridworldEnv(size=8).max_steps == 64
    assert GridworldEnv(size=16).max_steps == 256
    assert GridworldEnv(size=8, max_steps=10).max_steps == 10


@pytest.mark.parametrize("size,density", [(8, 0.1), (6, 0.3), (5, 0.0)])
def test_exactly_one_outcome_per_episode(size, density):
    env = GridworldEnv(size=size, density=density)
    rng = np.random.default_rng(size)
    seen = set()
    for ep in range(150):
        env.reset(seed=ep)
        total, steps = 0.0, 0
        while True:
            # biased towards the goal so that successes occur too
            a = int(rng.choice(4, p=[0.35, 0.15, 0.35, 0.15]))
            _, r, term, trunc, info = env.step(a)
            total += r
            steps += 1
            if term or trunc:
                break
            assert "outcome" not in info
        assert term != trunc
        assert info["outcome"] in OUTCOMES
        assert (info["outcome"] == TIMEOUT) == trunc
        assert steps <= env.max_steps
        terminal = {SUCCESS: 1.0, FAILURE: -1.0, TIMEOUT: -1.0}[info["outcome"]]
        assert total == pytest.approx(terminal - steps / size**2)
        seen.add(info["outcome"])
    assert SUCCESS in seen
    if density > 0:
        assert FAILURE in seen


# ---------------------------------------------------------------- observation
def test_observation_window_is_axis_aligned():
    env = make(8)
    place(env, (1, 1), [(3, 1), (3, 1), (1, 2)])
    obs = env.gen_obs()
    win = obs[: 4 * 49].reshape(4, 7, 7)  # [channel, dy, dx], agent at [3, 3]
    wall, obst, multi, goal = win
    assert wall[3, 2] == 1 and wall[2, 3] == 1  # left and up of (1,1) are walls
    assert wall[3, 4] == 0 and wall[4, 3] == 0
    assert wall[0, 0] == 1  # outside the grid counts as wall
    assert obst[3, 5] == 1 and multi[3, 5] == 1  # two obstacles at dx=+2
    assert obst[4, 3] == 1 and multi[4, 3] == 0  # one below
    assert obst.sum() == 2 and goal.sum() == 0
    assert obs[-6] == 0 and obs[-5] == 0  # position (1,1) -> (0,0)
    place(env, (5, 5), [])
    win = env.gen_obs()[: 4 * 49].reshape(4, 7, 7)
    assert win[3, 4, 4] == 1  # goal at dx=+1, dy=+1
    env.step(DOWN)
    obs = env.gen_obs()
    assert obs[-4:].tolist() == [0, 1, 0, 0]  # faces down (minigrid order right, down, left, up)
    assert obs[-6] == pytest.approx(4 / 5) and obs[-5] == pytest.approx(1.0)


def test_seeding_reproduces_episodes():
    def run(seed):
        env = GridworldEnv(size=8, density=0.2)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for a in [0, 2, 0, 2, 1, 3, 0, 0, 2, 2] * 3:
            obs, r, term, trunc, _ = env.step(a)
            out.append(obs)
            if term or trunc:
                break
        return np.stack(out)

    a, b, c = run(7), run(7), run(8)
    assert a.shape == b.shape and np.array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


# ---------------------------------------------------------------- gymnasium
def test_gymnasium_make_and_check_env():
    env = gym.make("dio_bench/Gridworld-v0", size=8, density=0.1, render_mode="rgb_array")
    assert isinstance(env.unwrapped, GridworldEnv)
    check_env(env.unwrapped, skip_render_check=True)  # rendering: see the next test (no "human" window in CI)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_render_rgb_array_shows_obstacles():
    env = GridworldEnv(size=8, density=0.2, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(2):
        img = env.render()
        assert img.shape == (8 * 32, 8 * 32, 3) and img.dtype == np.uint8
        balls = {(x, y) for x in range(8) for y in range(8) if isinstance(env.grid.get(x, y), Ball)}
        assert balls == set(map(tuple, env.obstacles.tolist()))
        env.step(2)


def test_adapter_reads_the_state_before_the_step():
    env = make(8)
    place(env, (3, 3), [(5, 3), (3, 4), (3, 4)])
    facts = gridworld_facts(env, RIGHT)
    assert all(f.endswith(".") for f in facts)
    assert set(facts) == {
        "move(1,0).", "obstacle(2,0,1).", "obstacle(0,1,1).", "obstacle(0,1,2).", "goal_dir(1,1).",
    }
    place(env, (1, 1), [])
    assert set(gridworld_facts(env, UP)) == {
        "move(0,0).", "blocked(-1,0).", "blocked(0,-1).", "goal_dir(1,1).",
    }


def test_scenarios_registered():
    from dio_bench import scenarios

    reg = scenarios.registry()
    for name, size, density in [
        ("gridworld-minimal", 8, 0.05), ("gridworld-intermediate", 8, 0.10),
        ("gridworld-dense", 8, 0.20), ("gridworld-large", 16, 0.10),
        ("gridworld-paper", 100, 0.10), ("gridworld-xl", 24, 0.10),
    ]:
        s = reg[name]
        assert s.family == "gridworld" and s.params == {"size": size, "density": density}
        assert s.S == size**2 and s.density == density
        assert set(budgets(s)) == {"smoke", "nightly", "full"}
        assert s.rules.name == "dynamic_obstacles.pl" and s.rules.exists()
        env = s.env()
        assert isinstance(env, GridworldEnv) and env.size == size
    # one behaviour version for the family's scenarios: one environment and adapter
    assert {reg[n].version for n in reg if reg[n].family == "gridworld"} == {1}
    s = reg["gridworld-intermediate"].with_params(density=0.3)
    env = s.env()
    env.reset(seed=0)
    assert len(env.obstacles) == round(0.3 * 36)
