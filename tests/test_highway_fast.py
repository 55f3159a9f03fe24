"""The highway fast path (envs/highway/fast.py) against highway-env's own classes: golden
rollouts at every density, random, heuristic and trained policies, one copy and the batched
copies of a trial, every vehicle's state compared bit for bit after every step."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.lane import StraightLane
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from dio_bench.envs.highway import DioHighwayEnv, HighwayVecEnv, fast, highway_facts, make_highway
from dio_bench.scenarios import get

DENSITIES = (0.5, 1.0, 1.5)
LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(5)


def vehicle_states(env) -> list[tuple]:
    """Everything of every vehicle that the next frame reads or a reader sees."""
    out = []
    for v in env.unwrapped.road.vehicles:
        out.append((type(v).__name__, float(v.position[0]), float(v.position[1]),
                    float(v.heading), float(v.speed), bool(v.crashed), tuple(v.lane_index),
                    tuple(int(k) if i == 2 else k for i, k in enumerate(v.target_lane_index)),
                    float(v.target_speed), float(getattr(v, "timer", 0.0)),
                    float(getattr(v, "DELTA", 0.0)), float(v.action["steering"]),
                    float(v.action["acceleration"]),
                    None if v.impact is None else tuple(map(float, v.impact))))
    return out


def careful(obs: np.ndarray) -> int:
    """A driver that keeps going: faster when the lane ahead is clear, else a free side lane,
    else slower (Kinematics rows: presence, x, y, vx, vy; x over +-200 m, y over +-12 m)."""
    rows = obs.reshape(5, 5)[1:]
    ahead = [(x * 200, y * 12) for p, x, y, _, _ in rows if p and 0 < x * 200 < 25]
    if not any(abs(dy) < 2 for _, dy in ahead):
        return FASTER
    for action, side in ((LANE_LEFT, -4), (LANE_RIGHT, 4)):
        if not any(abs(dy - side) < 2 and abs(dx) < 15 for dx, dy in
                   [(x * 200, y * 12) for p, x, y, _, _ in rows if p]):
            return action
    return SLOWER


def _paired(density: float, policy, episodes: int, seed: int) -> tuple[int, int, int]:
    """One fast env and highway-env's own, stepped together: (steps, episodes that crashed,
    lane changes the drivers decided)."""
    ours, ref = make_highway(density=density), make_highway(density=density, fast=False)
    assert type(ours.unwrapped) is DioHighwayEnv and type(ref.unwrapped) is not DioHighwayEnv
    rng = np.random.default_rng(seed)
    steps = crashes = changes = 0
    for ep in range(episodes):
        a, _ = ours.reset(seed=seed + ep)
        b, _ = ref.reset(seed=seed + ep)
        assert np.array_equal(a, b) and vehicle_states(ours) == vehicle_states(ref)
        obs = a
        while True:
            assert ours.unwrapped.fast_path()
            act = policy(obs, rng)
            before = [int(v.target_lane_index[2]) for v in ref.unwrapped.road.vehicles[1:]]
            assert highway_facts(ours.unwrapped, act) == highway_facts(ref.unwrapped, act)
            obs, ra, ta, ua, ia = ours.step(act)
            ob, rb, tb, ub, ib = ref.step(act)
            steps += 1
            assert np.array_equal(obs, ob) and (ra, ta, ua) == (rb, tb, ub)
            assert ia.get("outcome") == ib.get("outcome") and ia["speed"] == ib["speed"]
            assert vehicle_states(ours) == vehicle_states(ref), (density, ep, steps)
            after = [int(v.target_lane_index[2]) for v in ref.unwrapped.road.vehicles[1:]]
            changes += sum(a != b for a, b in zip(before, after))
            if ta or ua:
                crashes += ia["outcome"] == "failure"
                break
    ours.close()
    ref.close()
    return steps, crashes, changes


@pytest.mark.parametrize("density", DENSITIES)
def test_golden_rollouts_random_policy(density):
    random_policy = lambda obs, rng: int(rng.choice(5, p=[0.15, 0.4, 0.15, 0.15, 0.15]))
    steps, crashes, _ = _paired(density, random_policy, episodes=4, seed=100)
    assert steps >= 20 and crashes >= 1


@pytest.mark.parametrize("density", DENSITIES)
def test_golden_rollouts_careful_policy(density):
    """Long episodes: lane changes of the ego and of the drivers, MOBIL decisions and aborts."""
    steps, _, changes = _paired(density, lambda obs, rng: careful(obs), episodes=4, seed=200)
    assert steps >= 20 and changes >= 5


def test_golden_rollouts_trained_policy():
    """A PPO policy trained on the fast path (the smoke budget) replays the same episodes."""
    from stable_baselines3 import PPO

    scenario = get("highway-intermediate")
    venv = make_vec_env(lambda: scenario.env(), n_envs=4, seed=0, vec_env_cls=HighwayVecEnv)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(512)
    policy = lambda obs, rng: int(model.predict(obs, deterministic=True)[0])
    for density in DENSITIES:
        steps, _, _ = _paired(density, policy, episodes=2, seed=300)
        assert steps >= 2


@pytest.mark.parametrize("name", ["highway-sparse", "highway-intermediate", "highway-dense"])
def test_batched_copies_are_each_copy_alone(name):
    """HighwayVecEnv runs its copies' frames in one batch; each copy's episodes (and the
    auto-resets, terminal observations and infos) are those of highway-env's env alone."""
    scenario = get(name)
    assert scenario.vec_env_cls is HighwayVecEnv
    ours = make_vec_env(lambda: scenario.env(), n_envs=4, seed=5, vec_env_cls=HighwayVecEnv)
    ref = make_vec_env(lambda: scenario.reference().env(), n_envs=4, seed=5,
                       vec_env_cls=DummyVecEnv)
    calls = []
    real = fast.simulate
    fast.simulate = lambda envs, actions: (calls.append(len(envs)), real(envs, actions))
    try:
        assert np.array_equal(ours.reset(), ref.reset())
        rng = np.random.default_rng(1)
        ended = 0
        for _ in range(40):
            act = rng.integers(0, 5, size=4)
            oa, ra, da, ia = ours.step(act)
            ob, rb, db, ib = ref.step(act)
            assert np.array_equal(oa, ob) and np.array_equal(ra, rb) and np.array_equal(da, db)
            for x, y in zip(ia, ib):
                assert x.get("outcome") == y.get("outcome")
                assert np.array_equal(x.get("terminal_observation", 0),
                                      y.get("terminal_observation", 0))
            for x, y in zip(ours.envs, ref.envs):
                assert vehicle_states(x) == vehicle_states(y)
            ended += int(da.sum())
    finally:
        fast.simulate = real
    assert ended >= 4
    assert calls and max(calls) == 4  # the copies' frames ran in one batch


def test_fast_path_declines_what_it_was_not_written_for():
    env = make_highway(density=1.0)
    env.reset(seed=0)
    assert env.unwrapped.fast_path()
    env.unwrapped.road.record_history = True  # trajectories: highway-env's own frames
    assert not fast.supports(env.unwrapped)
    env.unwrapped.road.record_history = False
    env.unwrapped.road.vehicles[1].route = [("0", "1", 0)]
    assert not fast.supports(env.unwrapped)
    env.unwrapped.road.vehicles[1].route = None
    assert fast.supports(env.unwrapped)
    env.unwrapped.render_mode = "human"  # frames shown between decisions: highway-env's loop
    assert not fast.supports(env.unwrapped)
    env.unwrapped.render_mode = None
    env.unwrapped.fast = False
    assert not env.unwrapped.fast_path()
    env.close()


def test_fast_lane_coordinates_are_highway_envs():
    rng = np.random.default_rng(3)
    for _ in range(20):
        start = rng.normal(size=2) * 50
        end = start + rng.normal(size=2) * 1000
        lane = StraightLane(start, end, width=4.0)
        quick = fast.FastLane.of(lane)
        for p in rng.normal(size=(200, 2)) * 300:
            assert quick.local_coordinates(p) == lane.local_coordinates(p)
    network_lane = StraightLane([0.0, 4.0], [10000.0, 4.0], speed_limit=30)
    quick = fast.FastLane.of(network_lane)
    for p in rng.uniform([-10, -5], [2000, 15], size=(500, 2)):
        assert quick.local_coordinates(p) == network_lane.local_coordinates(p)


def test_collision_precheck_is_sound():
    """Wherever the fast path skips highway-env's polygon test (separated along one of the
    ego's axes), that test says (not intersecting, not about to): random near pairs."""
    rng = np.random.default_rng(4)
    skipped = tested = 0
    for _ in range(3000):
        ego = Vehicle(None, rng.uniform([0, -2], [10, 10]), rng.normal() * 0.2, rng.uniform(0, 35))
        other = Vehicle(None, ego.position + rng.uniform(-9, 9, size=2), rng.normal() * 0.2,
                     rng.uniform(0, 35))
        frames = fast.FastFrames.__new__(fast.FastFrames)
        frames.x = np.array([ego.position[0], other.position[0]])
        frames.y = np.array([ego.position[1], other.position[1]])
        frames.heading = np.array([ego.heading, other.heading], dtype=float)
        frames.speed = np.array([ego.speed, other.speed], dtype=float)
        frames.diagonal = np.array([ego.diagonal, other.diagonal])
        frames.ego_of, frames.others = np.array([0]), np.array([1])
        frames.crashed = np.zeros(2, dtype=bool)
        frames.has_impact = np.zeros(2, dtype=bool)
        frames.impact = np.zeros((2, 2))
        seen = []
        frames._shape = lambda i, f=frames: (seen.append(i), fast._Shape(
            np.array([f.x[i], f.y[i]]), f.heading[i], f.speed[i], f.diagonal[i]))[1]
        frames._collisions(0.2)
        truth = RoadObject._is_colliding(ego, other, 0.2)
        if seen:
            tested += 1
            assert bool(frames.crashed[0]) == bool(truth[0])
            assert bool(frames.has_impact[0]) == bool(truth[1])
        else:
            skipped += 1
            assert not truth[0] and not truth[1]
    assert skipped > 100 and tested > 100


def test_reference_scenario_keeps_identity_and_builds_highway_env():
    scenario = get("highway-intermediate")
    ref = scenario.reference()
    assert ref.name == scenario.name and ref.version == scenario.version
    assert ref.params == scenario.params and ref.vec_env_cls is None
    env = ref.env()
    assert type(env.unwrapped).__name__ == "HighwayEnvFast"
    env.close()
    assert get("gridworld-intermediate").reference() is None
    assert IDMVehicle.LANE_CHANGE_DELAY == 1.0  # the drivers' decision period the tests assume
