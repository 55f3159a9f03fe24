"""``dio-bench new NAME``: an installable scenario plugin package that works as generated
(``--kind method|algorithm``: a method or learner package, :mod:`dio_bench.scaffold_plugins`).

The package (``dio-bench-NAME``, import name ``dio_bench_NAME``) holds

- ``env.py``: a small gymnasium environment, a windy bridge: the agent crosses a bridge of
  ``length`` cells and ``lanes`` lanes; after every move a gust blows it one lane left or right
  with probability ``wind / 2`` each; off the bridge it falls (``failure``), at the far end it
  arrives (``success``), after ``max_steps`` steps it gives up (``timeout``);
- ``adapter.py``: (state, action) -> ProbLog facts;
- ``NAME_fall.pl``: a rule pack with one label, ``fall`` = P(the agent falls off | s, a), exact
  for the default wind;
- ``scenarios.py``: the ``Scenario(...)`` registration (budgets, realised, libraries, PPO
  defaults), loaded by dio-bench through the ``dio_bench.scenarios`` entry point;
- ``tests/``: the scenario contract, the pack against stepped copies of the environment, the
  pack's calibration on random rollouts.

``pip install -e DIR`` and ``dio-bench list`` shows ``NAME-small``; ``docs/adding-a-scenario.md``
walks through writing such a package for a real third-party environment.
"""

from __future__ import annotations

import keyword
import re
from pathlib import Path
from string import Template

from dio_bench.errors import DioError

_NAME = re.compile(r"^[a-z][a-z0-9]*(?:-[a-z0-9]+)*$")

#: the package's pyproject.toml, for every kind (:data:`PACKAGES` fills in what differs)
PYPROJECT = '''\
[build-system]
requires = ["setuptools>=64"]
build-backend = "setuptools.build_meta"

[project]
name = "dio-bench-$name"
version = "0.1.0"
description = "$description"
requires-python = ">=3.10"
dependencies = [$dependencies]

# $entry_comment
[project.entry-points."dio_bench.$group"]
$name = "$entry"

[tool.setuptools.packages.find]
where = ["src"]

[tool.setuptools.package-data]
$pkg = ["$data"]

[tool.pytest.ini_options]
testpaths = ["tests"]
'''

#: per kind, what its pyproject.toml says: description, dependencies, the entry point (its
#: group and what it names, with why) and the data files the package ships
PACKAGES = {
    "scenario": {
        "description": "dio-bench scenarios: $name (a windy bridge; scaffolded by dio-bench new)",
        "dependencies": '"dio-bench", "gymnasium>=1.0", "numpy"',
        "entry_comment": "dio-bench imports this module when it looks for scenarios: it "
                         "registers them",
        "group": "scenarios", "entry": "$pkg.scenarios", "data": "*.pl"},
    "method": {
        "description": "A dio-bench method: $name (scaffolded by dio-bench new --kind method)",
        "dependencies": '"dio-bench", "numpy"',
        "entry_comment": "dio-bench finds the method through this entry point; its name is the "
                         "method's name",
        "group": "methods", "entry": "$pkg.method:$cls", "data": "*.yml"},
    "algorithm": {
        "description": "A dio-bench algorithm: $name (scaffolded by dio-bench new --kind "
                       "algorithm)",
        "dependencies": '"dio-bench", "numpy"',
        "entry_comment": "dio-bench finds the algorithm through this entry point; its name is "
                         "the algorithm's name",
        "group": "algorithms", "entry": "$pkg.learner:ALGORITHM", "data": "*.yml"},
}

README = '''\
# dio-bench-$name

A [dio-bench](https://example.invalid/dio-bench) scenario plugin, scaffolded by
`dio-bench new $name`: a windy bridge (`src/$pkg/env.py`), its adapter
(`adapter.py`), a rule pack with one label, `fall` (`${name_}_fall.pl`), and the
registration (`scenarios.py`).

```bash
pip install -e .                  # dio-bench finds the scenarios through the entry point
pytest                            # the scenario contract, the pack against the environment
dio-bench list                    # ... $name-small
dio-bench check --scenario $name-small
dio-bench check src/$pkg/${name_}_fall.pl --scenario $name-small
dio-bench run $name-small --budget smoke
```

Replace the environment, adapter and rules with yours; keep the tests passing.
'''

INIT = '''\
"""dio-bench scenarios: $name (scaffolded by ``dio-bench new``)."""
'''

ENV = '''\
"""A windy bridge: cross it without being blown into the river.

The bridge is ``length`` cells long (x = 0 .. length-1) and ``lanes`` lanes wide
(lane 0 = the left edge .. lanes-1 = the right edge). The agent starts at x = 0 in the middle
lane. Actions: 0 forward (x + 1), 1 left (lane - 1), 2 right (lane + 1). After the move a gust
blows the agent one lane left or right, with probability ``wind / 2`` each (no gust with
probability 1 - wind). The episode ends in exactly one outcome (``info["outcome"]``):

- ``failure``: the agent left the bridge (its lane is < 0 or >= lanes): it fell, reward -1;
- ``success``: it reached x = length - 1 on the bridge, reward +1;
- ``timeout``: ``max_steps`` (default 4 * length) steps went by, reward -1.

Every step also costs 1 / (length * lanes). The environment's randomness is all in
``self.np_random`` (seeded by ``reset(seed=...)``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

FORWARD, LEFT, RIGHT = 0, 1, 2
#: action -> (dx, lane change)
MOVES = {FORWARD: (1, 0), LEFT: (0, -1), RIGHT: (0, 1)}


class BridgeEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    action_names = ("forward", "left", "right")

    def __init__(self, length: int = 8, lanes: int = 3, wind: float = 0.2,
                 max_steps: int | None = None, render_mode: str | None = None):
        if length < 2 or lanes < 1:
            raise ValueError(f"need length >= 2 and lanes >= 1, got {length}, {lanes}")
        if not 0.0 <= wind <= 1.0:
            raise ValueError(f"wind is a probability, got {wind}")
        self.length, self.lanes, self.wind = int(length), int(lanes), float(wind)
        self.max_steps = int(max_steps) if max_steps is not None else 4 * self.length
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(3)
        # (x, lane), each normalised to [0, 1]
        self.observation_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.x, self.lane, self.steps = 0, self.lanes // 2, 0

    def _obs(self) -> np.ndarray:
        lane = min(max(self.lane, 0), self.lanes - 1)
        return np.array([self.x / (self.length - 1), lane / max(self.lanes - 1, 1)],
                        dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.x, self.lane, self.steps = 0, self.lanes // 2, 0
        return self._obs(), {}

    def step(self, action):
        dx, dlane = MOVES[int(action)]
        gust = 0
        u = self.np_random.random()
        if u < self.wind / 2:
            gust = -1
        elif u < self.wind:
            gust = 1
        self.x = min(self.x + dx, self.length - 1)
        self.lane += dlane + gust
        self.steps += 1
        reward = -1.0 / (self.length * self.lanes)
        terminated = truncated = False
        info: dict[str, Any] = {"gust": gust}
        if not 0 <= self.lane < self.lanes:
            reward -= 1.0
            terminated = True
            info["outcome"] = "failure"
        elif self.x == self.length - 1:
            reward += 1.0
            terminated = True
            info["outcome"] = "success"
        elif self.steps >= self.max_steps:
            reward -= 1.0
            truncated = True
            info["outcome"] = "timeout"
        return self._obs(), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        cell = 24
        img = np.zeros(((self.lanes + 2) * cell, self.length * cell, 3), dtype=np.uint8)
        img[:] = (40, 90, 200)                                   # the river
        img[cell:-cell] = (150, 150, 150)                        # the bridge
        img[cell:-cell, -cell:] = (60, 180, 75)                  # the far end
        row = min(max(self.lane, -1), self.lanes) + 1
        img[row * cell + 4:(row + 1) * cell - 4, self.x * cell + 4:(self.x + 1) * cell - 4] = \\
            (220, 40, 40)                                        # the agent
        return img
'''

ADAPTER = '''\
"""The adapter: the facts of (s_t, a_t) for ``${name_}_fall.pl``, read *before* the step."""

from __future__ import annotations

from typing import Any

from $pkg.env import MOVES


def bridge_facts(env, action: Any) -> list[str]:
    """``move(D).``: the lane change the action asks for (-1 left, 0 forward, 1 right);
    ``room(left, N).`` / ``room(right, N).``: the lanes between the agent and each edge."""
    e = env.unwrapped
    _, dlane = MOVES[int(action)]
    return [f"move({dlane}).", f"room(left,{e.lane}).",
            f"room(right,{e.lanes - 1 - e.lane})."]
'''

RULES = '''\
% Windy bridge: P(the agent falls off the bridge on this step | s_t, a_t).
%
% Input facts (from $pkg.adapter:bridge_facts), read before the step:
%   move(D)        the lane change the action asks for: -1 (left), 0 (forward), 1 (right)
%   room(Side, N)  the lanes between the agent and the bridge's Side edge (left, right)
% Both have few values: context inputs (dio_key), one small circuit per combination.
dio_key(move/1).
dio_key(room/2).

dio_label(fall, -1).

% After the move a gust blows the agent one lane left or right with probability WIND/2 each.
% This pack models the scenario's default wind, 0.2 (a scenario at another wind needs its
% own pack: `dio-bench check` shows the mismatch).
0.1::gust(-1); 0.8::gust(0); 0.1::gust(1).

shift(D) :- move(M), gust(G), D is M + G.
fall :- shift(D), room(left, L), D < -L.
fall :- shift(D), room(right, R), D > R.
'''

SCENARIOS = '''\
"""The $name scenarios, registered with dio-bench when this module is imported (dio-bench
imports it through the ``dio_bench.scenarios`` entry point in pyproject.toml)."""

from __future__ import annotations

from pathlib import Path

from dio_bench.scenarios import FAILURE, Budget, Scenario, outcome_is, register

from $pkg.adapter import bridge_facts
from $pkg.env import BridgeEnv

RULES = Path(__file__).with_name("${name_}_fall.pl")

register(Scenario(
    name="$name-small",
    family="$name",
    description="An 8-cell, 3-lane windy bridge (wind 0.2): do not fall into the river.",
    make_env=BridgeEnv,
    params={"length": 8, "lanes": 3, "wind": 0.2},
    adapter=bridge_facts,
    rules=RULES,
    # S of the translation unit: the number of cells, so that an episode's shaping stays
    # smaller than its terminal reward
    scale=lambda p: p["length"] * p["lanes"],
    budgets={
        "smoke": Budget(frames=4096, seeds=1, deploy_episodes=20, betas=(0.0, 1.0)),
        "nightly": Budget(frames=50_000, seeds=2, deploy_episodes=100),
        "full": Budget(frames=200_000, seeds=5, deploy_episodes=500),
    },
    # `--densities` sweeps the wind (the pack is exact at 0.2 only)
    density_param="wind",
    density_range=(0.0, 1.0),
    # the penalty arm: a fall is the episode's failure (and a step's cost, info["cost"])
    realised={"fall": outcome_is(FAILURE)},
    # the constrained learners' limit on the mean cost per episode (lagrangian, ...)
    cost_limit=0.1,
    optimal_length=lambda p: p["length"] - 1,
    # PPO defaults for this family (dio-bench's hyperparameter table has no entry for it):
    # 4 envs x 128 steps = 512 frames per update
    hyperparams={"ppo": {"n_envs": 4, "n_steps": 128, "batch_size": 64}},
    # versions recorded with (and hashed into) every trial
    libraries=("dio-bench-$name",),
))
'''

TEST = '''\
"""The $name scenario keeps dio-bench's contract, and its rule pack describes the bridge."""

from __future__ import annotations

import numpy as np
import pytest

import $pkg.scenarios  # noqa: F401 - registers the scenarios (also when not installed)
from dio_bench import Oracle, check
from dio_bench.scenarios import FAILURE, get, outcome_is

from $pkg.adapter import bridge_facts
from $pkg.env import BridgeEnv

SCENARIO = "$name-small"


def test_scenario_keeps_the_contract():
    results = check.contract(get(SCENARIO))
    assert all(ok for _, ok, _ in results), check.format_contract(SCENARIO, results)


@pytest.mark.parametrize("lane", range(3))
@pytest.mark.parametrize("action", range(3))
def test_fall_matches_stepped_copies(lane, action):
    """P(fall) of the pack against the fall frequency of 2,000 stepped copies of the env."""
    env = BridgeEnv()
    env.reset(seed=0)
    env.lane = lane
    p = Oracle.from_file(get(SCENARIO).rules).query(bridge_facts(env, action))["fall"]
    n = 2000
    freq = check.stepped_frequency(env, action, outcome_is(FAILURE), n)
    assert abs(freq - p) <= 4 * np.sqrt(max(p * (1 - p), 1e-4) / n) + 1e-12, (freq, p)


def test_pack_is_calibrated_on_random_rollouts():
    report = check.calibration(get(SCENARIO).rules, get(SCENARIO), episodes=100)
    [fall] = report.labels
    assert fall.ok, fall.verdict
    assert fall.events > 0 and fall.brier < fall.base_brier
'''

FILES = {
    "README.md": README,
    "src/$pkg/__init__.py": INIT,
    "src/$pkg/env.py": ENV,
    "src/$pkg/adapter.py": ADAPTER,
    "src/$pkg/${name_}_fall.pl": RULES,
    "src/$pkg/scenarios.py": SCENARIOS,
    "tests/test_${name_}.py": TEST,
}


def names(name: str) -> dict[str, str]:
    """The names a plugin called ``name`` uses: family, import package, file stem, class."""
    if not _NAME.match(name):
        raise DioError(f"invalid name {name!r}: use lowercase letters, digits and single '-' "
                       f"(e.g. bridge, windy-bridge), starting with a letter")
    name_ = name.replace("-", "_")
    if keyword.iskeyword(name_):
        raise DioError(f"invalid name {name!r}: a Python keyword")
    return {"name": name, "name_": name_, "pkg": f"dio_bench_{name_}",
            "cls": "".join(part.capitalize() for part in name.split("-"))}


#: what ``dio-bench new --kind`` writes
KINDS = tuple(PACKAGES)


def _taken(name: str, kind: str) -> str | None:
    """What already registers ``name`` as a ``kind`` (None where it is free)."""
    from dio_bench import algorithms, methods
    from dio_bench.scenarios import families

    registered = {"scenario": families, "method": methods.registry,
                  "algorithm": algorithms.registry}[kind]()
    if name not in registered:
        return None
    return {"scenario": "a scenario family", "method": "a method",
            "algorithm": "an algorithm"}[kind] + f" {name!r}"


def templates(name: str, kind: str) -> dict[str, str]:
    """The files of a ``kind`` plugin called ``name``: path -> text."""
    from dio_bench import scaffold_plugins

    subs = names(name)
    subs.update(kind=kind, target=subs["cls"] if kind == "method" else "ALGORITHM")
    subs.update({k: Template(v).substitute(subs) for k, v in PACKAGES[kind].items()})
    chosen = {"pyproject.toml": PYPROJECT,
              **(FILES if kind == "scenario" else scaffold_plugins.files(kind))}
    return {Template(rel).substitute(subs): Template(text).substitute(subs)
            for rel, text in chosen.items()}


def scaffold(name: str, directory: str | Path | None = None, kind: str = "scenario") -> Path:
    """Write the ``kind`` plugin package for ``name`` (a scenario family, a method or a
    learner) into ``directory`` (default ``./NAME``), which must not exist or be empty;
    returns it."""
    if kind not in KINDS:
        raise DioError(f"unknown kind {kind!r} (choose from {', '.join(KINDS)})")
    written = templates(name, kind)
    taken = _taken(name, kind)
    if taken:
        raise DioError(f"{taken} is already registered; choose another name")
    root = Path(directory) if directory is not None else Path(name)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise DioError(f"{root} already exists and is not an empty directory")
    try:
        for rel, text in written.items():
            path = root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
    except OSError as err:
        raise DioError(f"cannot write the package into {root}: {err.strerror}") from None
    return root
