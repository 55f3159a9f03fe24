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

The simulator is :class:`DioHighwayEnv`: highway-env's ``HighwayEnvFast`` with its simulation
frames computed for all vehicles at once (:mod:`.fast`; :class:`HighwayVecEnv` batches the
copies of a trial too) and the Kinematics observation built on arrays -- the same episodes bit
for bit, 10-18x the steps/s of highway-env's own classes (docs/highway.md, "Speed").
``make_highway(..., fast=False)`` builds highway-env's own env, the reference.

The family is a package, one module per reason to change: :mod:`.sim` the env and the
gymnasium id ``dio_bench/Highway-v0`` (``gymnasium.make("dio_bench/Highway-v0", density=1.0,
render_mode="rgb_array")``; keyword arguments as :func:`make_highway`), :mod:`.adapter` the
facts (:func:`highway_facts`) for ``rules/highway_crash.pl`` (and its placebo
``rules/highway_crash_placebo.pl``), :mod:`.fast` the vectorised frames; this module registers
the ``highway-*`` scenarios.
"""

from __future__ import annotations

from dio_bench.envs.highway.adapter import (BEHIND_GAP, BESIDE_GAP, CLOSING_BINS, GAP_BINS,
                                            SPEED_BINS, highway_facts)
from dio_bench.envs.highway.sim import (ACTIONS, DURATION, GYM_ID, POLICY_FREQUENCY,
                                        VEHICLES_PER_DENSITY, DioHighwayEnv, HighwayVecEnv,
                                        HighwayWrapper, highway_config, make_highway,
                                        vehicles_for)
from dio_bench.costs import COST_LIMIT
from dio_bench.scenarios import FAILURE, Scenario, outcome_is, register, rule_pack

__all__ = ["HighwayWrapper", "DioHighwayEnv", "HighwayVecEnv", "make_highway", "highway_facts", "ACTIONS",
           "vehicles_for", "GAP_BINS", "CLOSING_BINS", "SPEED_BINS", "BESIDE_GAP", "BEHIND_GAP",
           "GYM_ID", "DURATION", "POLICY_FREQUENCY", "VEHICLES_PER_DENSITY", "highway_config"]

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
            # the constrained learners' limit, fixed before any of their runs: at most one episode
            # in ten (one agent-episode in ten) may end in a crash, on average (docs/protocol.md)
            cost_limit=COST_LIMIT,
            libraries=("highway-env",),
            vec_env_cls=HighwayVecEnv,
            reference_env={"fast": False},
        )
    )
