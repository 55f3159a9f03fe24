"""The highway adapter: the ego's (s_t, a_t) as ground facts for ``rules/highway_crash*.pl``."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym

from dio_bench.envs.highway.sim import ACTIONS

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
