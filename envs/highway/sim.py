"""The highway simulator: highway-env's ``HighwayEnvFast`` made faster with the same episodes,
and its gymnasium wrapper (the rules are the package docstring's)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401 - registers highway-env's own ids
import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import KinematicObservation
from highway_env.envs.highway_env import HighwayEnvFast
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.utils import lmap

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
# highway-fast-v0 with the same dynamics, minus two costs that do not shape them (docs/highway.md,
# "Speed"): the Kinematics observation without pandas, and the neighbour search of the IDM/MOBIL
# drivers answered from one per-frame table of the vehicles' lane coordinates instead of
# re-projecting every vehicle for every query. Both return exactly what highway-env computes (the
# tests replay whole episodes against highway-env's own classes bit for bit); anything outside
# the straight highway they were written for falls back to highway-env's code.

def _horizontal(lane) -> bool:
    """A straight lane along +x: its longitudinal coordinate is x - x0 and its lateral one
    y - y0, exactly (the dot products with (1, 0) and (-0, 1) add an exact zero)."""
    return (type(lane) is StraightLane and float(lane.direction[0]) == 1.0
            and float(lane.direction[1]) == 0.0)


class _FrameRoad(Road):
    """highway-env's ``Road``; while the drivers decide (``act``, positions fixed) neighbour
    queries read one table of lane coordinates per frame. Same answers, same tie-breaking."""

    _frame: dict | None = None

    def act(self) -> None:
        if self.objects or self.neighbour_vehicles_connected_lanes:
            return super().act()
        self._frame = {"pos": np.array([v.position for v in self.vehicles], dtype=float),
                       "index": {id(v): i for i, v in enumerate(self.vehicles)}, "lanes": {}}
        try:
            for vehicle in self.vehicles:
                vehicle.act()
        finally:
            self._frame = None

    def _lane_table(self, lane) -> list[tuple[float, int]]:
        """(longitudinal coordinate, list index) of the vehicles on ``lane`` (highway-env's
        ``on_lane`` with margin 1), in the order of ``self.vehicles``."""
        table = self._frame["lanes"].get(id(lane))
        if table is None:
            pos = self._frame["pos"]
            s = pos[:, 0] - lane.start[0]
            lat = pos[:, 1] - lane.start[1]
            on = ((np.abs(lat) <= lane.width_at(0.0) / 2 + 1)
                  & (-lane.VEHICLE_LENGTH <= s) & (s < lane.length + lane.VEHICLE_LENGTH))
            table = self._frame["lanes"][id(lane)] = [(float(s[j]), int(j))
                                                      for j in np.flatnonzero(on)]
        return table

    def neighbour_vehicles(self, vehicle, lane_index=None):
        if self._frame is None:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        if not _horizontal(lane):
            return super().neighbour_vehicles(vehicle, lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        me = self._frame["index"].get(id(vehicle))
        s_front = s_rear = None
        j_front = j_rear = None
        for s_v, j in self._lane_table(lane):  # highway-env's loop, comparisons and ties
            if j == me:
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front, j_front = s_v, j
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear, j_rear = s_v, j
        return (None if j_front is None else self.vehicles[j_front],
                None if j_rear is None else self.vehicles[j_rear])


_KINEMATICS = ("presence", "x", "y", "vx", "vy")


class _ArrayKinematics(KinematicObservation):
    """highway-env's Kinematics observation built with numpy instead of pandas (the same
    vehicles, the same arithmetic in the same order, so the same float32 values)."""

    def observe(self) -> np.ndarray:
        if (not self.env.road or self.order != "sorted"
                or not set(self.features) <= set(_KINEMATICS)):
            return super().observe()
        ego = self.observer_vehicle
        close = self.env.road.close_objects_to(
            ego, self.env.PERCEPTION_DISTANCE, count=self.vehicles_count - 1,
            see_behind=self.see_behind, sort=True, vehicles_only=not self.include_obstacles)
        ev = ego.velocity
        rows = [(1.0, ego.position[0], ego.position[1], ev[0], ev[1])]
        for v in close[-self.vehicles_count + 1:]:
            vv = v.velocity
            if self.absolute:
                rows.append((1.0, v.position[0], v.position[1], vv[0], vv[1]))
            else:  # Vehicle.to_dict(origin): own value minus the origin's
                rows.append((1.0, v.position[0] - ego.position[0], v.position[1] - ego.position[1],
                             vv[0] - ev[0], vv[1] - ev[1]))
        table = np.array(rows, dtype=np.float64)
        cols = {f: table[:, k] for k, f in enumerate(_KINEMATICS)}
        if self.normalize:
            self._normalize_columns(cols)
        obs = np.zeros((self.vehicles_count, len(self.features)), dtype=np.float64)
        for k, f in enumerate(self.features):
            obs[: len(rows), k] = cols[f]
        return obs.astype(self.space().dtype)

    def _normalize_columns(self, cols: dict[str, np.ndarray]) -> None:
        if not self.features_range:
            self.normalize_obs({})  # let highway-env set its default ranges
        for feature, (lo, hi) in self.features_range.items():
            if feature in self.features:  # as normalize_obs does it, column by column
                col = lmap(cols[feature], [lo, hi], [-1, 1])
                cols[feature] = np.clip(col, -1, 1) if self.clip else col


class DioHighwayEnv(HighwayEnvFast):
    """highway-env's ``highway-fast-v0`` (``HighwayEnvFast``) with the array-based observation
    and neighbour search above; dynamics, randomness, rewards and rendering are highway-env's."""

    def _create_road(self) -> None:
        # HighwayEnv._create_road with the frame-table Road
        self.road = _FrameRoad(
            network=RoadNetwork.straight_road_network(self.config["lanes_count"],
                                                      speed_limit=30),
            np_random=self.np_random,
            record_history=self.config["show_trajectories"],
            neighbour_vehicles_connected_lanes=self.config["neighbour_vehicles_connected_lanes"],
        )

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


def make_highway(density: float = 1.0, duration: int = DURATION, render_mode: str | None = None,
                 **config: Any) -> gym.Env:
    """A ``highway-fast-v0`` env at ``density`` (extra keys update highway-env's config);
    ``render_mode`` (None, ``"rgb_array"`` or ``"human"``) goes to highway-env."""
    cfg = highway_config(density, duration)
    cfg.update(config)
    return HighwayWrapper(DioHighwayEnv(config=cfg, render_mode=render_mode))


# gymnasium checks a requested render_mode against its entry point's metadata
make_highway.metadata = HighwayWrapper.metadata  # type: ignore[attr-defined]

#: ``gymnasium.make(GYM_ID, density=..., duration=..., render_mode=..., **highway_env_config)``
GYM_ID = "dio_bench/Highway-v0"
if GYM_ID not in gym.registry:
    gym.register(GYM_ID, entry_point="dio_bench.envs.highway:make_highway")
