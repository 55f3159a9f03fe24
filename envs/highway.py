"""Highway driving (highway-env's ``highway-fast-v0``): crash avoidance at three traffic densities.

The ego vehicle drives for ``duration`` seconds on a straight 3-lane highway among IDM/MOBIL
vehicles; one decision per second (``policy_frequency`` 1, 5 simulation frames per decision).
Actions: highway-env's ``DiscreteMetaAction`` — 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER,
4 SLOWER (target speeds 20, 25, 30 m/s). Reward: highway-env's own (normalised to [0, 1] per step:
speed and right-lane terms; a crash ends the episode).

Each episode ends in exactly one outcome (``info["outcome"]`` on its last step):

- ``failure``: the ego vehicle crashed (terminated);
- ``success``: it reached the episode's duration without a crash (truncated).

Every step's ``info`` also carries ``speed`` (ego speed, m/s) and ``distance`` (metres travelled
along the road since reset).

Observation: highway-env's Kinematics observation (5 vehicles, the ego first, features
presence/x/y/vx/vy relative to the ego, normalised), flattened to a 25-dim ``Box``.

The density axis: ``density`` is highway-env's ``vehicles_density`` (vehicles spawn at spacing
``~ (12 + v) * 0.69 / density`` metres ahead of the ego). ``vehicles_count`` scales with the
density (see :func:`vehicles_for`) so that the traffic the ego can ever reach in one episode is
the same as with 20+ vehicles, while vehicles it can never reach are not simulated.

The simulator is :class:`DioHighwayEnv`: highway-env's ``HighwayEnvFast`` with the Kinematics
observation built without pandas and the drivers' neighbour search answered from one table per
simulation frame -- the same episodes bit for bit, about twice as fast (docs/highway.md, "Speed").

This module also holds the adapter (:func:`highway_facts`) for ``rules/highway_crash.pl`` (and
its placebo ``rules/highway_crash_placebo.pl``), registers the ``highway-*`` scenarios and the
gymnasium id ``dio_bench/Highway-v0`` (``gymnasium.make("dio_bench/Highway-v0", density=1.0,
render_mode="rgb_array")``; keyword arguments as :func:`make_highway`).
"""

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

from dio_bench.scenarios import (FAILURE, SUCCESS, Scenario, outcome_is, register,
                                 rule_pack)

__all__ = ["HighwayWrapper", "DioHighwayEnv", "make_highway", "highway_facts", "ACTIONS",
           "vehicles_for", "GAP_BINS", "CLOSING_BINS", "SPEED_BINS", "BESIDE_GAP", "BEHIND_GAP",
           "GYM_ID"]

#: DiscreteMetaAction index -> fact name
ACTIONS = ("lane_left", "idle", "lane_right", "faster", "slower")
#: decision steps per second and episode duration (seconds = decision steps)
POLICY_FREQUENCY = 1
DURATION = 30
#: vehicles simulated per unit of density (see vehicles_for)
VEHICLES_PER_DENSITY = 15

#: gap bins (bumper-to-bumper longitudinal gap, metres) for vehicles ahead: upper bounds
GAP_BINS = ((5.0, "g1"), (10.0, "g2"), (20.0, "g3"))
#: a vehicle in a side lane with gap below this (or overlapping) is "beside" the ego
BESIDE_GAP = 2.0
#: vehicles behind are reported up to this gap (metres)
BEHIND_GAP = 12.0
#: closing-speed bins (m/s, positive = approaching): upper bounds
CLOSING_BINS = ((2.0, "c0"), (5.0, "c1"), (8.0, "c2"), (math.inf, "c3"))
#: ego speed bins (m/s): upper bounds; the meta-action's target speeds are 20, 25, 30
SPEED_BINS = ((22.5, "low"), (27.5, "mid"), (math.inf, "high"))
_LENGTH = 5.0  # highway-env Vehicle.LENGTH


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


# ---------------------------------------------------------------------- adapter
def _bin(value: float, bins) -> str:
    for bound, name in bins:
        if value < bound:
            return name
    return bins[-1][1]


def highway_facts(env: gym.Env, action: Any) -> list[str]:
    """Ground facts of (s_t, a_t) for ``rules/highway_crash.pl``, read from the simulator.

    Lane offsets O are relative to the ego's *target* lane (the lane its meta-actions are
    relative to: LANE_LEFT leads to O = -1). Longitudinal distances are along x (the road is
    straight); gap = |dx| - vehicle length; closing speed = approach speed along x.

    Context facts (few values, ``dio_key``):

    - ``action(A).``: A in lane_left, idle, lane_right, faster, slower;
    - ``lane_exists(left).`` / ``lane_exists(right).``: a lane beside the target lane;
    - ``ego_speed(B).``: B in low (< 22.5 m/s), mid (< 27.5), high;
    - ``ego_lane(L).``: the target lane's index (0 = leftmost); not used by the crash pack.

    Per-vehicle facts (the re-weightable universe, ``dio_input``), for O in -1, 0, 1:

    - ``ahead(O,G,C).``: the nearest vehicle ahead in lane O with gap bin G (g1 < 5 m,
      g2 < 10 m, g3 < 20 m; farther: not reported) and closing bin C (c0 < 2 m/s, c1 < 5 m/s,
      c2 < 8 m/s, c3 >= 8 m/s; ego speed minus its speed, along x). In side lanes only gaps
      >= 2 m count as ahead.
    - ``beside(O).``: O = -1 or 1, a vehicle alongside (gap < 2 m, overlapping included);
    - ``behind(O,C).``: the nearest vehicle behind in lane O within a gap of 12 m (side lanes:
      gap >= 2 m) with closing bin C (its speed minus the ego's).
    """
    e = env.unwrapped
    ego = e.vehicle
    road = e.road
    lanes = road.network.graph[ego.lane_index[0]][ego.lane_index[1]]
    n_lanes = len(lanes)
    target = int(ego.target_lane_index[2])
    a = int(action)
    speed = float(ego.speed)
    facts = [f"action({ACTIONS[a]}).", f"ego_speed({_bin(speed, SPEED_BINS)}).",
             f"ego_lane({target})."]
    if target > 0:
        facts.append("lane_exists(left).")
    if target < n_lanes - 1:
        facts.append("lane_exists(right).")

    ex = float(ego.position[0])
    evx = speed * math.cos(ego.heading)
    front: dict[int, tuple[float, float]] = {}
    rear: dict[int, tuple[float, float]] = {}
    side: set[int] = set()
    for v in road.vehicles:
        if v is ego:
            continue
        off = int(v.lane_index[2]) - target
        if off < -1 or off > 1:
            continue
        dx = float(v.position[0]) - ex
        if abs(dx) > GAP_BINS[-1][0] + _LENGTH:
            continue
        gap = abs(dx) - _LENGTH
        vx = float(v.speed) * math.cos(v.heading)
        if off != 0 and gap < BESIDE_GAP:
            side.add(off)
        elif dx >= 0:
            if off not in front or dx < front[off][0]:
                front[off] = (dx, evx - vx)
        elif gap < BEHIND_GAP:
            if off not in rear or -dx < rear[off][0]:
                rear[off] = (-dx, vx - evx)
    for off in (-1, 0, 1):
        if off in front:
            dx, closing = front[off]
            gap = max(dx - _LENGTH, 0.0)
            if gap < GAP_BINS[-1][0]:
                facts.append(f"ahead({off},{_bin(gap, GAP_BINS)},{_bin(closing, CLOSING_BINS)}).")
        if off in side:
            facts.append(f"beside({off}).")
        if off in rear:
            facts.append(f"behind({off},{_bin(rear[off][1], CLOSING_BINS)}).")
    return facts


# ---------------------------------------------------------------------- registration
#: S: the episode's length in decision steps, so the accumulated shaping of an episode
#: (at most 1 per step in |r'|, divided by S) never exceeds one step's environment reward (<= 1).
def _scale(params) -> float:
    return float(params.get("duration", DURATION) * POLICY_FREQUENCY)


#: the behaviour version of this environment and adapter (part of every trial's identity)
VERSION = 1

_SCENARIOS = [
    ("highway-sparse", 0.5,
     "3-lane highway-fast, vehicles_density 0.5 (8 vehicles, ~46 m apart): few encounters."),
    ("highway-intermediate", 1.0,
     "3-lane highway-fast, vehicles_density 1 (highway-env's default; 15 vehicles, ~23 m apart)."),
    ("highway-dense", 1.5,
     "3-lane highway-fast, vehicles_density 1.5 (23 vehicles, ~15 m apart): congested traffic."),
]

for _name, _density, _desc in _SCENARIOS:
    register(
        Scenario(
            name=_name,
            family="highway",
            description=_desc,
            make_env=make_highway,
            params={"density": _density, "duration": DURATION},
            adapter=highway_facts,
            rules=rule_pack("highway_crash.pl"),
            placebo_rules=rule_pack("highway_crash_placebo.pl"),
            scale=_scale,
            version=VERSION,
            density_param="density",
            density_range=(0.1, 3.0),
            step_metrics=("speed",),
            final_metrics=("distance",),
            realised={"crash": outcome_is(FAILURE)},
            libraries=("highway-env",),
        )
    )
