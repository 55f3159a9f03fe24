"""The highway simulator: highway-env's ``HighwayEnvFast`` made faster with the same episodes,
and its gymnasium wrapper (the rules are the package docstring's)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401 - registers highway-env's own ids
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv
from highway_env.envs.common.observation import KinematicObservation
from highway_env.envs.highway_env import HighwayEnvFast
from highway_env.utils import lmap

from dio_bench.envs.highway import fast as _fast
from dio_bench.scenarios import FAILURE, SUCCESS

#: DiscreteMetaAction index -> fact name
ACTIONS = ("lane_left", "idle", "lane_right", "faster", "slower")
#: decision steps per second and episode duration (seconds = decision steps)
POLICY_FREQUENCY = 1
DURATION = 30
#: vehicles simulated per unit of density (see vehicles_for)
VEHICLES_PER_DENSITY = 15

def vehicles_for(density: float) -> int:
    """Vehicles simulated at ``density``: the ego (30 m/s at most) gains at most ~300 m on the
    traffic in 30 s; at density d the k-th vehicle spawns ~23 k / d m ahead, so 15 d vehicles
    cover ~350 m and vehicles beyond that can never be reached."""
    return max(4, int(math.ceil(VEHICLES_PER_DENSITY * density)))


def highway_config(density: float, duration: int = DURATION) -> dict[str, Any]:
    """highway-env configuration of a scenario at ``density``."""
    return {
        "observation": {"type": "Kinematics", "vehicles_count": 5,
                        "features": ["presence", "x", "y", "vx", "vy"], "absolute": False,
                        "normalize": True},
        "action": {"type": "DiscreteMetaAction"},
        "lanes_count": 3,
        "vehicles_count": vehicles_for(density),
        "vehicles_density": float(density),
        "duration": int(duration),
        "simulation_frequency": 5,
        "policy_frequency": POLICY_FREQUENCY,
    }


# ---------------------------------------------------------------------- simulator
# highway-fast-v0 with the same episodes, faster (docs/highway.md, "Speed"): the simulation frames
# on arrays (:mod:`.fast`), the Kinematics observation on arrays instead of pandas, and the lanes'
# coordinates in Python floats. Each computes exactly what highway-env computes (the tests replay
# whole episodes against highway-env's own classes bit for bit); a road outside what they were
# written for runs highway-env's own code.

_KINEMATICS = ("presence", "x", "y", "vx", "vy")


class _ArrayKinematics(KinematicObservation):
    """highway-env's Kinematics observation computed on arrays instead of pandas and per-vehicle
    calls (the same vehicles in the same order, the same arithmetic, so the same float32
    values; tests/test_highway_fast.py compares them with highway-env's own)."""

    _dtype = None

    def observe(self) -> np.ndarray:
        road = self.env.road
        ego = self.observer_vehicle
        if (not road or road.objects or self.order != "sorted" or ego is None
                or type(ego.lane) not in _fast.STRAIGHT
                or not set(self.features) <= set(_KINEMATICS)):
            return super().observe()
        vs = road.vehicles
        me = next(i for i, v in enumerate(vs) if v is ego)
        pos = np.array([v.position for v in vs], dtype=np.float64)
        heading = np.array([v.heading for v in vs], dtype=np.float64)
        speed = np.array([v.speed for v in vs], dtype=np.float64)
        # Road.close_objects_to: within the perception distance, sorted (stably) by the
        # distance along the ego's lane, the nearest count
        dx, dy = pos[:, 0] - pos[me, 0], pos[:, 1] - pos[me, 1]
        keep = np.sqrt(dx * dx + dy * dy) < self.env.PERCEPTION_DISTANCE
        keep[me] = False
        lane = ego.lane
        s = ((pos[:, 0] - lane.start[0]) * lane.direction[0]
             + (pos[:, 1] - lane.start[1]) * lane.direction[1])  # lane.local_coordinates[0]
        along = s - s[me]
        if not self.see_behind:
            keep &= -2 * ego.LENGTH < along
        idx = np.flatnonzero(keep)
        close = idx[np.argsort(np.abs(along[idx]), kind="stable")][: self.vehicles_count - 1]
        close = close[-self.vehicles_count + 1:]
        vx, vy = speed * np.cos(heading), speed * np.sin(heading)  # Vehicle.velocity
        table = np.empty((1 + len(close), 5))
        table[:, 0] = 1.0
        table[0, 1:] = pos[me, 0], pos[me, 1], vx[me], vy[me]
        if self.absolute:
            table[1:, 1], table[1:, 2] = pos[close, 0], pos[close, 1]
            table[1:, 3], table[1:, 4] = vx[close], vy[close]
        else:  # Vehicle.to_dict(origin): own value minus the origin's
            table[1:, 1], table[1:, 2] = pos[close, 0] - pos[me, 0], pos[close, 1] - pos[me, 1]
            table[1:, 3], table[1:, 4] = vx[close] - vx[me], vy[close] - vy[me]
        cols = {f: table[:, k] for k, f in enumerate(_KINEMATICS)}
        if self.normalize:
            self._normalize_columns(cols)
        obs = np.zeros((self.vehicles_count, len(self.features)), dtype=np.float64)
        for k, f in enumerate(self.features):
            obs[: len(table), k] = cols[f]
        if self._dtype is None:
            self._dtype = self.space().dtype
        return obs.astype(self._dtype)

    def _normalize_columns(self, cols: dict[str, np.ndarray]) -> None:
        if not self.features_range:
            self.normalize_obs({})  # let highway-env set its default ranges
        for feature, (lo, hi) in self.features_range.items():
            if feature in self.features:  # as normalize_obs does it, column by column
                col = lmap(cols[feature], [lo, hi], [-1, 1])
                cols[feature] = np.clip(col, -1, 1) if self.clip else col


class DioHighwayEnv(HighwayEnvFast):
    """highway-env's ``highway-fast-v0`` (``HighwayEnvFast``) with the array-based observation
    and neighbour search above, and its simulation frames on the fast path
    (:mod:`~dio_bench.envs.highway.fast`) wherever that path supports the road; dynamics,
    randomness, rewards and rendering are highway-env's."""

    #: False: highway-env's own per-vehicle frames (the reference the fast path is tested on)
    fast: bool = True
    #: set by :class:`HighwayVecEnv` when it has run this step's frames with the other copies
    _presimulated: bool = False

    def _reset(self) -> None:
        self._presimulated = False
        super()._reset()

    def fast_path(self) -> bool:
        """Whether the next step's frames run on the fast path."""
        return self.fast and _fast.supports(self)

    def _simulate(self, action=None) -> None:
        if self._presimulated:
            self._presimulated = False
        elif self.fast_path():
            _fast.simulate([self], [action])
        else:
            super()._simulate(action)

    def _create_road(self) -> None:
        super()._create_road()
        _fast.fast_lanes(self.road.network)

    def define_spaces(self) -> None:
        super().define_spaces()
        if type(self.observation_type) is KinematicObservation:
            self.observation_type = _ArrayKinematics(self, **self.config["observation"])

    def render(self):
        if self.render_mode is None and self.spec is None:  # highway-env asserts on a spec
            gym.logger.warn("render() without a render_mode: make the env with "
                            "render_mode='rgb_array' (or 'human')")
            return None
        return super().render()


class HighwayWrapper(gym.Wrapper):
    """Flat observation + the outcome protocol + ``speed`` and ``distance`` in ``info``.

    Rendering is highway-env's (``render_mode`` given to the inner env): ``rgb_array`` frames
    are ``(screen_height, screen_width, 3)`` uint8, 150 x 600 by default.
    """

    #: highway-env renders both; one frame per decision step, replayed at 2x real time
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 2 * POLICY_FREQUENCY}

    def __init__(self, env: gym.Env):
        super().__init__(env)
        shape = env.observation_space.shape
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(int(np.prod(shape)),),
                                            dtype=np.float32)
        self.action_space = env.action_space
        self._x0 = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        ego = self.env.unwrapped.vehicle
        self._x0 = float(ego.position[0])
        info = {**info, "speed": float(ego.speed), "distance": 0.0}
        return np.asarray(obs, dtype=np.float32).ravel(), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(int(action))
        ego = self.env.unwrapped.vehicle
        info = dict(info)
        info["speed"] = float(ego.speed)
        info["distance"] = float(ego.position[0]) - self._x0
        crashed = bool(info.get("crashed", ego.crashed))
        if crashed:
            terminated, truncated = True, False  # a crash on the last step is still a crash
            info["outcome"] = FAILURE
        elif terminated or truncated:
            # highway-fast terminates only on a crash (offroad_terminal is off): what ends an
            # episode without one is its duration
            truncated, terminated = True, False
            info["outcome"] = SUCCESS
        return np.asarray(obs, dtype=np.float32).ravel(), float(reward), terminated, truncated, info


class HighwayVecEnv(DummyVecEnv):
    """SB3's ``DummyVecEnv`` whose highway copies run their simulation frames in one batch
    (:func:`~dio_bench.envs.highway.fast.simulate` over all their roads): each copy's episodes
    are the ones it would have alone, and everything else of a step (observation, reward,
    wrappers, auto-reset) is DummyVecEnv's, copy by copy."""

    def step_wait(self):
        batch = [(env, int(action)) for env, action in
                 zip((e.unwrapped for e in self.envs), self.actions)
                 if isinstance(env, DioHighwayEnv) and env.fast_path()]
        if batch and len({(e.config["simulation_frequency"], e.config["policy_frequency"])
                          for e, _ in batch}) == 1:
            _fast.simulate([e for e, _ in batch], [a for _, a in batch])
            for env, _ in batch:
                env._presimulated = True
        return super().step_wait()


def make_highway(density: float = 1.0, duration: int = DURATION, render_mode: str | None = None,
                 fast: bool = True, **config: Any) -> gym.Env:
    """A ``highway-fast-v0`` env at ``density`` (extra keys update highway-env's config);
    ``render_mode`` (None, ``"rgb_array"`` or ``"human"``) goes to highway-env. ``fast=False``
    builds highway-env's own ``HighwayEnvFast``: the reference, with the same episodes."""
    cfg = highway_config(density, duration)
    cfg.update(config)
    env = (DioHighwayEnv if fast else HighwayEnvFast)(config=cfg, render_mode=render_mode)
    return HighwayWrapper(env)


# gymnasium checks a requested render_mode against its entry point's metadata
make_highway.metadata = HighwayWrapper.metadata  # type: ignore[attr-defined]

#: ``gymnasium.make(GYM_ID, density=..., duration=..., render_mode=..., **highway_env_config)``
GYM_ID = "dio_bench/Highway-v0"
if GYM_ID not in gym.registry:
    gym.register(GYM_ID, entry_point="dio_bench.envs.highway:make_highway")
