"""The highway fast path: highway-env's simulation frames computed for all vehicles at once.

highway-env steps each vehicle in Python: per frame every IDM/MOBIL driver searches its
neighbours, runs its controllers and integrates its bicycle model with scalar numpy calls, and
that per-vehicle Python is where a step's time goes (docs/highway.md, "Speed"). This module
computes the same frames on arrays -- one numpy call per operation for all vehicles -- on the
straight multi-lane road that the ``highway-*`` scenarios use.

Same episodes, bit for bit: every array expression is highway-env's scalar expression with the
same operations in the same order (IEEE arithmetic is elementwise, and numpy's transcendental
functions give an element the same result in an array as alone), comparisons and tie-breaking
are highway-env's, and the rare, branchy parts -- the rectangle collision test and the start
of an episode -- are highway-env's own code. Where a road is outside what this module was
written for (other vehicle classes, obstacles, curved lanes, routes, trajectory history,
connected-lane neighbour search, a lane's end within reach) :func:`supports` says no and the
env runs highway-env's own ``_simulate``. ``tests/test_highway_fast.py`` replays episodes of
both at every density, random and trained policies, and compares every vehicle's state after
every step.

Sequential semantics kept: highway-env's ``Road.act`` lets the drivers decide one after the
other, and a driver that aborts its lane change reads the targets of those that decided before
it in the same frame. The MOBIL decisions read only the frame's fixed positions and speeds, so
they are computed for all drivers at once; the aborts are then applied in vehicle order.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

_PI = np.pi
_TWO_PI = 2 * np.pi
_EPS = 1e-2  # utils.not_zero's default
_SQRT_AB2 = 2 * np.sqrt(-IDMVehicle.COMFORT_ACC_MAX * IDMVehicle.COMFORT_ACC_MIN)
_NONE = -1  # "no vehicle" in index arrays


def _not_zero(x: np.ndarray) -> np.ndarray:
    """utils.not_zero, elementwise."""
    return np.where(np.abs(x) > _EPS, x, np.where(x >= 0, _EPS, -_EPS))


def _where(mask: np.ndarray) -> np.ndarray:
    """np.flatnonzero of a 1-d mask, without its Python wrappers."""
    return mask.nonzero()[0]


def _clip(x, lo, hi):
    """np.clip without its Python dispatch (the same values)."""
    return np.minimum(np.maximum(x, lo), hi)


def _wrap_to_pi(x: np.ndarray) -> np.ndarray:
    """utils.wrap_to_pi, elementwise."""
    return ((x + _PI) % _TWO_PI) - _PI


class _Shape:
    """What highway-env's collision test reads of a vehicle, for :meth:`RoadObject._is_colliding`
    called on the fast path's state (so that the test is highway-env's own code)."""

    LENGTH = Vehicle.LENGTH
    WIDTH = Vehicle.WIDTH
    polygon = RoadObject.polygon
    direction = RoadObject.direction
    velocity = Vehicle.velocity
    _is_colliding = RoadObject._is_colliding

    def __init__(self, position: np.ndarray, heading: float, speed: float, diagonal: float):
        self.position, self.heading, self.speed, self.diagonal = position, heading, speed, diagonal


class FastLane(StraightLane):
    """highway-env's ``StraightLane`` whose ``local_coordinates`` computes in Python floats what
    highway-env's computes with ``np.dot`` -- the same two products and one sum, so the same
    values -- for the per-vehicle calls that remain outside the frames (spawning vehicles at a
    reset, the ego's meta-actions): about four times cheaper per call."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._frame = (float(self.start[0]), float(self.start[1]),
                       float(self.direction[0]), float(self.direction[1]),
                       float(self.direction_lateral[0]), float(self.direction_lateral[1]))

    @classmethod
    def of(cls, lane: StraightLane) -> "FastLane":
        return cls(lane.start, lane.end, width=lane.width, line_types=lane.line_types,
                   forbidden=lane.forbidden, speed_limit=lane.speed_limit, priority=lane.priority)

    def local_coordinates(self, position) -> tuple[float, float]:
        sx, sy, d0, d1, l0, l1 = self._frame
        dx = float(position[0]) - sx
        dy = float(position[1]) - sy
        return dx * d0 + dy * d1, dx * l0 + dy * l1


#: the lane classes the fast path reads as straight lanes
STRAIGHT = (StraightLane, FastLane)


def fast_lanes(network) -> None:
    """Replace every plain ``StraightLane`` of ``network`` by its :class:`FastLane`."""
    for tos in network.graph.values():
        for lanes in tos.values():
            lanes[:] = [FastLane.of(lane) if type(lane) is StraightLane else lane
                        for lane in lanes]


def _lanes(road) -> list | None:
    """The road's lanes if it is one straight multi-lane road along +x, else None."""
    graph = road.network.graph
    if len(graph) != 1:
        return None
    (_from, tos), = graph.items()
    if len(tos) != 1:
        return None
    (_to, lanes), = tos.items()
    for lane in lanes:
        if (type(lane) not in STRAIGHT or lane.forbidden or lane.speed_limit is None
                or float(lane.direction[0]) != 1.0 or float(lane.direction[1]) != 0.0
                or float(lane.start[0]) != 0.0 or float(lane.heading) != 0.0):
            return None
    return lanes


#: a vehicle nearer the end of its lane than this (m) leaves the fast path's road model
#: (``follow_road`` would switch lanes; nothing in a 30 s episode gets close)
_END_MARGIN = 200.0


def supports(env) -> bool:
    """Whether the fast path computes exactly what highway-env would for ``env``'s road."""
    road = env.road
    vehicles = road.vehicles
    lanes = _lanes(road)
    if (lanes is None or road.objects or road.record_history
            or road.neighbour_vehicles_connected_lanes
            or env.config.get("manual_control") or len(env.controlled_vehicles) != 1
            or env.render_mode == "human" or getattr(env, "_record_video_wrapper", None)
            or env.steps % int(env.config["simulation_frequency"]
                               // env.config["policy_frequency"])
            or not vehicles or vehicles[0] is not env.controlled_vehicles[0]
            or type(vehicles[0]) is not MDPVehicle):
        return False
    length = min(lane.length for lane in lanes)
    for i, v in enumerate(vehicles):
        if i and (type(v) is not IDMVehicle or not v.enable_lane_change or v.check_collisions):
            return False
        if (v.route or not v.collidable or not v.solid or v.lane_index is None
                or v.LENGTH != Vehicle.LENGTH or v.WIDTH != Vehicle.WIDTH
                or not (0.0 <= float(v.position[0]) < length - _END_MARGIN)):
            return False
    ego = vehicles[0]
    return bool(ego.check_collisions)


class FastFrames:
    """The vehicles of one or more roads (one per env copy) as arrays, stepped frame by frame
    as highway-env's ``Road.act`` + ``Road.step`` would step each road, and written back into
    the vehicle objects. Roads never see each other: a lane belongs to one road, and every
    search is restricted to the vehicles of the lane's road."""

    def __init__(self, roads: list) -> None:
        self.vehicles = [v for road in roads for v in road.vehicles]
        vs = self.vehicles
        n = self.n = len(vs)
        lanes_of = [_lanes(road) for road in roads]
        #: global lane ids: road r's lane k is lane_offset[r] + k
        self.lanes = [lane for lanes in lanes_of for lane in lanes]
        self.lane_offset = np.cumsum([0] + [len(lanes) for lanes in lanes_of])[:-1]
        self.lane_road = np.repeat(np.arange(len(roads)), [len(lanes) for lanes in lanes_of])
        self.lane_count = np.array([len(lanes) for lanes in lanes_of])
        sizes = [len(road.vehicles) for road in roads]
        self.road = np.repeat(np.arange(len(roads)), sizes)  # each vehicle's road
        self.first = np.cumsum([0] + sizes)[:-1]  # each road's controlled vehicle
        lanes = self.lanes
        self.lane_y = np.array([float(lane.start[1]) for lane in lanes])
        self.lane_width = np.array([float(lane.width) for lane in lanes])
        self.lane_half = self.lane_width / 2  # width_at(s) / 2
        self.lane_length = np.array([float(lane.length) for lane in lanes])
        self.lane_limit = np.array([float(lane.speed_limit) for lane in lanes])
        self.lane_heading = np.array([lane.heading for lane in lanes])
        #: (lanes, vehicles): the lane and the vehicle are on the same road
        self.same_road = self.lane_road[:, None] == self.road[None, :]
        pos = np.array([v.position for v in vs], dtype=np.float64)
        self.x = pos[:, 0].copy()
        self.y = pos[:, 1].copy()
        self.heading = np.array([v.heading for v in vs], dtype=np.float64)
        self.speed = np.array([v.speed for v in vs], dtype=np.float64)
        base = self.lane_offset[self.road]
        self.lane = base + np.array([int(v.lane_index[2]) for v in vs], dtype=np.int64)
        self.target = base + np.array([int(v.target_lane_index[2]) for v in vs],
                                      dtype=np.int64)
        self.target_speed = np.array([v.target_speed for v in vs], dtype=np.float64)
        self.crashed = np.array([bool(v.crashed) for v in vs])
        self.impact = np.array([(0.0, 0.0) if v.impact is None else v.impact for v in vs],
                               dtype=np.float64)
        self.has_impact = np.array([v.impact is not None for v in vs])
        self.diagonal = np.array([v.diagonal for v in vs], dtype=np.float64)
        # the IDM drivers' own parameters (each road's first vehicle is its MDPVehicle)
        self.timer = np.array([getattr(v, "timer", 0.0) for v in vs], dtype=np.float64)
        self.delta = np.array([getattr(v, "DELTA", IDMVehicle.DELTA) for v in vs],
                              dtype=np.float64)
        self.steer = np.array([float(v.action["steering"]) for v in vs], dtype=np.float64)
        self.accel = np.array([float(v.action["acceleration"]) for v in vs], dtype=np.float64)
        self.idm = np.ones(n, dtype=bool)
        self.idm[self.first] = False
        self.index = np.arange(n)
        # every vehicle that is not a road's first, with its road's first: the collision pairs
        self.others = _where(self.idm)
        self.ego_of = self.first[self.road[self.others]]

    # ------------------------------------------------------------------ neighbours
    def _on_lanes(self) -> np.ndarray:
        """(lanes, vehicles): highway-env's ``lane.on_lane(position, margin=1)``."""
        lat = self.y[None, :] - self.lane_y[:, None]
        s = self.x[None, :]
        return ((np.abs(lat) <= self.lane_half[:, None] + 1)
                & (-StraightLane.VEHICLE_LENGTH <= s)
                & (s < self.lane_length[:, None] + StraightLane.VEHICLE_LENGTH)
                & self.same_road)

    def _neighbours(self, on: np.ndarray, who: np.ndarray, lane: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """``Road.neighbour_vehicles(who[k], lane[k])`` for every k: (front, rear) indices,
        :data:`_NONE` where there is none. highway-env's loop keeps the last of equal fronts
        (``s_v <= s_front``) and the first of equal rears (``s_v > s_rear``)."""
        x = self.x
        cand = on[lane] & (self.index[None, :] != who[:, None])
        s = x[who][:, None]
        xs = x[None, :]
        ahead = cand & (s <= xs)
        behind = cand & (xs < s)
        fkey = np.where(ahead, xs, np.inf)
        fmin = fkey.min(axis=1, keepdims=True)
        fhit = ahead & (fkey == fmin)
        front = np.where(np.logical_or.reduce(fhit, axis=1),
                         self.n - 1 - fhit[:, ::-1].argmax(axis=1), _NONE)
        rkey = np.where(behind, xs, -np.inf)
        rmax = rkey.max(axis=1, keepdims=True)
        rhit = behind & (rkey == rmax)
        rear = np.where(np.logical_or.reduce(rhit, axis=1), rhit.argmax(axis=1), _NONE)
        return front, rear

    # ------------------------------------------------------------------ driver models
    def _desired_gap(self, ego: np.ndarray, front: np.ndarray) -> np.ndarray:
        """IDMVehicle.desired_gap(ego, front), projected."""
        c, s = self.cos_h[ego], self.sin_h[ego]
        v = self.speed[ego]
        fc, fs = self.cos_h[front], self.sin_h[front]
        fv = self.speed[front]
        # np.dot(ego.velocity - front.velocity, ego.direction), velocity = speed * direction
        dv = (v * c - fv * fc) * c + (v * s - fv * fs) * s
        return (IDMVehicle.DISTANCE_WANTED + v * IDMVehicle.TIME_WANTED) + v * dv / _SQRT_AB2

    def _acceleration(self, ego: np.ndarray, front: np.ndarray, delta: np.ndarray
                      ) -> np.ndarray:
        """IDMVehicle.acceleration(ego_vehicle=ego, front_vehicle=front) with the deciding
        driver's ``DELTA``; 0 where there is no ego vehicle, no gap term where no front."""
        out = np.zeros(len(ego))
        has = ego != _NONE
        if not np.count_nonzero(has):
            return out
        e, f, d = ego[has], front[has], delta[has]
        ts = _clip(self.target_speed[e], 0, self.lane_limit[self.lane[e]])
        v = self.speed[e]
        acc = IDMVehicle.COMFORT_ACC_MAX * (
            1 - np.power(np.where(v > 0, v, 0.0) / np.abs(_not_zero(ts)), d))
        hasf = f != _NONE
        if np.count_nonzero(hasf):
            ef, ff = e[hasf], f[hasf]
            gap = self.x[ff] - self.x[ef]  # lane_distance_to along a lane on +x from x = 0
            ratio = self._desired_gap(ef, ff) / _not_zero(gap)
            acc[hasf] = acc[hasf] - IDMVehicle.COMFORT_ACC_MAX * (ratio * ratio)
        out[has] = acc
        return out

    def _mobil(self, on: np.ndarray, who: np.ndarray, lane: np.ndarray) -> np.ndarray:
        """IDMVehicle.mobil(lane) of driver who[k] for candidate lane[k] (no routes)."""
        m = len(who)
        fronts, rears = self._neighbours(on, np.concatenate([who, who]),
                                         np.concatenate([lane, self.lane[who]]))
        new_pre, old_pre = fronts[:m], fronts[m:]
        new_fol, old_fol = rears[:m], rears[m:]
        # the six IDM accelerations of the MOBIL criterion, in one batch
        acc = self._acceleration(
            np.concatenate([new_fol, new_fol, who, who, old_fol, old_fol]),
            np.concatenate([new_pre, who, new_pre, old_pre, who, old_pre]),
            np.concatenate([self.delta[who]] * 6))
        (new_fol_a, new_fol_pred_a, self_pred_a, self_a, old_fol_a,
         old_fol_pred_a) = acc.reshape(6, m)
        jerk = self_pred_a - self_a + IDMVehicle.POLITENESS * (
            new_fol_pred_a - new_fol_a + old_fol_pred_a - old_fol_a)
        safe = ~(new_fol_pred_a < -IDMVehicle.LANE_CHANGE_MAX_BRAKING_IMPOSED)
        return safe & ~(jerk < IDMVehicle.LANE_CHANGE_MIN_ACC_GAIN)

    def _lane_policies(self, on: np.ndarray) -> None:
        """IDMVehicle.change_lane_policy of every driver, in highway-env's vehicle order."""
        live = self.idm & ~self.crashed
        changing = live & (self.lane != self.target)
        deciding = live & ~changing & (IDMVehicle.LANE_CHANGE_DELAY < self.timer)  # do_every
        if not (np.count_nonzero(changing) or np.count_nonzero(deciding)):
            return
        decided: dict[int, int] = {}
        if np.count_nonzero(deciding):
            self.timer[deciding] = 0
            d = _where(deciding)
            lo = self.lane_offset[self.road[d]]
            hi = lo + self.lane_count[self.road[d]]
            # network.side_lanes: the left candidates, then the right ones (which override)
            who = np.concatenate([d, d])
            cand = np.concatenate([self.lane[d] - 1, self.lane[d] + 1])
            ok = (cand >= np.concatenate([lo, lo])) & (cand < np.concatenate([hi, hi]))
            c = np.where(ok, cand, 0)
            x, y = self.x[who], self.y[who]
            ok &= ((np.abs(y - self.lane_y[c]) <= 2 * self.lane_width[c])  # is_reachable_from
                   & (0 <= x) & (x < self.lane_length[c] + StraightLane.VEHICLE_LENGTH))
            ok &= ~(np.abs(self.speed[who]) < 1)  # only when moving
            who, cand = who[ok], cand[ok]
            if len(who):
                yes = self._mobil(on, who, cand)
                decided = dict(zip(who[yes].tolist(), cand[yes].tolist()))
        for i in sorted(set(_where(changing).tolist()) | decided.keys()):
            if i in decided:
                self.target[i] = decided[i]
            else:
                self._maybe_abort(i)

    def _maybe_abort(self, i: int) -> None:
        """The lane-change abort of change_lane_policy: another controlled vehicle already
        moving into the same lane, ahead within the desired gap."""
        tgt = self.target[i]
        others = _where((self.lane != tgt) & (self.target == tgt) & (self.index != i)
                        & (self.road == self.road[i]))
        if not len(others):
            return
        d = self.x[others] - self.x[i]
        d_star = self._desired_gap(np.full(len(others), i), others)
        for k in range(len(others)):  # highway-env's loop breaks at the first
            if 0 < d[k] < d_star[k]:
                self.target[i] = self.lane[i]
                return

    def _steering(self, who: np.ndarray) -> np.ndarray:
        """ControlledVehicle.steering_control(target lane) (act's second clip to the same
        bounds changes nothing)."""
        tl = self.target[who]
        lat = self.y[who] - self.lane_y[tl]
        v = _not_zero(self.speed[who])
        lateral_speed_command = -ControlledVehicle.KP_LATERAL * lat
        heading_command = np.arcsin(_clip(lateral_speed_command / v, -1, 1))
        heading_ref = self.lane_heading[tl] + _clip(heading_command, -_PI / 4, _PI / 4)
        heading_rate_command = ControlledVehicle.KP_HEADING * _wrap_to_pi(
            heading_ref - self.heading[who])
        slip_angle = np.arcsin(_clip(Vehicle.LENGTH / 2 / v * heading_rate_command, -1, 1))
        steering = np.arctan(2 * np.tan(slip_angle))
        m = ControlledVehicle.MAX_STEERING_ANGLE
        return _clip(steering, -m, m)

    def _act(self) -> None:
        """Road.act: every vehicle's steering and acceleration command."""
        # the headings' direction, once per frame (elementwise: the values highway-env's
        # per-vehicle np.cos/np.sin give)
        self.cos_h, self.sin_h = np.cos(self.heading), np.sin(self.heading)
        on = self._on_lanes()
        self._lane_policies(on)
        live = ~self.crashed
        live[self.first] = True  # the controlled vehicles' act runs even after a crash
        who = _where(live)
        if len(who):
            self.steer[who] = self._steering(who)
        egos = self.first
        self.accel[egos] = MDPVehicle.KP_A * (self.target_speed[egos] - self.speed[egos])
        drivers = _where(self.idm & live)
        if len(drivers):
            # IDM on the current lane and, while changing lanes, on the target lane: one batch
            moving = drivers[self.lane[drivers] != self.target[drivers]]
            who = np.concatenate([drivers, moving])
            front, _ = self._neighbours(on, who, np.concatenate([self.lane[drivers],
                                                                 self.target[moving]]))
            acc = self._acceleration(who, front, self.delta[who])
            a, a2 = acc[:len(drivers)], acc[len(drivers):]
            if len(moving):
                k = np.searchsorted(drivers, moving)
                a[k] = np.where(a2 < a[k], a2, a[k])  # min(a, a2), as highway-env's min
            self.accel[drivers] = _clip(a, -IDMVehicle.ACC_MAX, IDMVehicle.ACC_MAX)

    def _step(self, dt: float) -> None:
        """Road.step(dt): every vehicle's Vehicle.step, then the controlled vehicle's
        collision checks against every other vehicle, in vehicle order."""
        self.timer[self.idm] += dt
        crashed = self.crashed
        steer = np.where(crashed, 0.0, self.steer)
        accel = np.where(crashed, -1.0 * self.speed, self.accel)
        v = self.speed
        accel = np.where(v > Vehicle.MAX_SPEED, np.minimum(accel, 1.0 * (Vehicle.MAX_SPEED - v)),
                         np.where(v < Vehicle.MIN_SPEED,
                                  np.maximum(accel, 1.0 * (Vehicle.MIN_SPEED - v)), accel))
        self.steer, self.accel = steer, accel
        beta = np.arctan(1 / 2 * np.tan(steer))
        hb = self.heading + beta
        self.x = self.x + (v * np.cos(hb)) * dt
        self.y = self.y + (v * np.sin(hb)) * dt
        if np.count_nonzero(self.has_impact):
            hit = self.has_impact
            self.x[hit] += self.impact[hit, 0]
            self.y[hit] += self.impact[hit, 1]
            self.crashed = crashed | hit
            self.has_impact = np.zeros(self.n, dtype=bool)
        self.heading = self.heading + v * np.sin(beta) / (Vehicle.LENGTH / 2) * dt
        self.speed = v + accel * dt
        self._closest_lanes()
        self._collisions(dt)

    def _closest_lanes(self) -> None:
        """RoadNetwork.get_closest_lane_index(position, heading): lane.distance_with_heading's
        sum, first minimum."""
        s = self.x
        angle = np.abs(_wrap_to_pi(self.heading[None, :] - self.lane_heading[:, None]))
        dist = (np.abs(self.y[None, :] - self.lane_y[:, None])
                + np.maximum(s[None, :] - self.lane_length[:, None], 0)
                + np.maximum(0 - s, 0)[None, :] + 1.0 * angle)
        self.lane = np.where(self.same_road, dist, np.inf).argmin(axis=0)

    #: a margin (m) far above rounding: pairs this close to a test's boundary go to the exact test
    _NEAR = 1e-6

    def _collisions(self, dt: float) -> None:
        """Vehicle.handle_collisions(ego, other) for every other vehicle, in order.

        highway-env's spherical pre-check, then a second one that no rounding can fool: a pair
        separated along one of the ego's own axes by more than both half-extents and the
        relative displacement is separated on that axis of highway-env's polygon test too, so
        that test would return (False, False) -- no effect. Every other pair goes to
        highway-env's own test (``RoadObject._is_colliding``)."""
        x, y, h, v = self.x, self.y, self.heading, self.speed
        e, o = self.ego_of, self.others
        dx, dy = x[o] - x[e], y[o] - y[e]
        reach = (self.diagonal[e] + self.diagonal[o]) / 2 + v[e] * dt
        near = _where(np.sqrt(dx * dx + dy * dy) <= reach + self._NEAR)
        if not len(near):
            return
        c, s = np.cos(h), np.sin(h)
        j, i = o[near], e[near]
        ddx = (v[i] * c[i] - v[j] * c[j]) * dt  # displacement_a - displacement_b
        ddy = (v[i] * s[i] - v[j] * s[j]) * dt
        half_l, half_w = Vehicle.LENGTH / 2, Vehicle.WIDTH / 2
        cos_rel = np.abs(c[i] * c[j] + s[i] * s[j])  # |u_ego . u_other|
        sin_rel = np.abs(c[i] * s[j] - s[i] * c[j])  # |u_ego . w_other|
        along = (np.abs(c[i] * dx[near] + s[i] * dy[near]) - half_l
                 - (half_l * cos_rel + half_w * sin_rel) - np.abs(c[i] * ddx + s[i] * ddy))
        across = (np.abs(c[i] * dy[near] - s[i] * dx[near]) - half_w
                  - (half_l * sin_rel + half_w * cos_rel) - np.abs(c[i] * ddy - s[i] * ddx))
        close = ~((along > self._NEAR) | (across > self._NEAR))
        for a, b in zip(i[close].tolist(), j[close].tolist()):  # in vehicle order
            intersecting, will_intersect, transition = self._shape(a)._is_colliding(
                self._shape(b), dt)
            if will_intersect:
                self.impact[a] = transition / 2
                self.impact[b] = -transition / 2
                self.has_impact[a] = self.has_impact[b] = True
            if intersecting:
                self.crashed[a] = self.crashed[b] = True

    def _shape(self, i: int) -> _Shape:
        return _Shape(np.array([self.x[i], self.y[i]]), self.heading[i], self.speed[i],
                      self.diagonal[i])

    # ------------------------------------------------------------------ public
    def frame(self, dt: float) -> None:
        """One simulation frame: Road.act() then Road.step(dt)."""
        self._act()
        self._step(dt)

    def write_back(self) -> None:
        """Put the arrays back into highway-env's vehicle objects (rendering, the adapter and
        highway-env's own reward, termination and observation read them)."""
        lanes = self.lanes
        base = self.lane_offset[self.road]
        local_lane = (self.lane - base).tolist()
        local_target = (self.target - base).tolist()
        x, y = self.x.tolist(), self.y.tolist()
        heading, speed = self.heading.tolist(), self.speed.tolist()
        crashed, has_impact = self.crashed.tolist(), self.has_impact.tolist()
        steer, accel, timer = self.steer.tolist(), self.accel.tolist(), self.timer.tolist()
        idm, lane = self.idm.tolist(), self.lane.tolist()
        for i, v in enumerate(self.vehicles):
            v.position[0] = x[i]
            v.position[1] = y[i]
            v.heading = heading[i]
            v.speed = speed[i]
            road_part = v.lane_index[:2]
            v.lane_index = (*road_part, local_lane[i])
            v.lane = lanes[lane[i]]
            if int(v.target_lane_index[2]) != local_target[i]:
                v.target_lane_index = (*road_part, local_target[i])
            v.crashed = crashed[i]
            v.impact = self.impact[i].copy() if has_impact[i] else None
            v.action = {"steering": steer[i], "acceleration": accel[i]}
            if idm[i]:
                v.timer = timer[i]


def simulate(envs: list, actions: list) -> None:
    """AbstractEnv._simulate(action) of every env on the fast path, all roads in one batch
    (the caller has checked :func:`supports` for each -- no manual control, a decision step --
    and that their frames agree)."""
    env = envs[0]
    frames = int(env.config["simulation_frequency"] // env.config["policy_frequency"])
    dt = 1 / env.config["simulation_frequency"]
    for env, action in zip(envs, actions):  # the decision, as _simulate's first frame does
        if action is not None:
            env.action_type.act(action)
    state = FastFrames([env.road for env in envs])
    for _ in range(frames):
        state.frame(dt)
    state.write_back()
    for env in envs:
        env.steps += frames
        env.enable_auto_render = False


__all__ = ["FastFrames", "FastLane", "STRAIGHT", "fast_lanes", "simulate", "supports"]
