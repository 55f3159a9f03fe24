"""``dio-bench new NAME --kind method|algorithm``: installable method and learner plugins.

A method package (``dio-bench-NAME``) holds ``method.py``: the *worst hazard* penalty, a small
but real shaping, R = r_rl + alpha * min_L I(L) P(L | s, a) / S (only the single most
dangerous undesirable label shapes the reward, where DIO sums over all of them), its test (the
reward equals that formula on the oracle's own answers, step by step), and a README.

A learner package holds ``learner.py``: PPO whose learning rate falls linearly over training
to a fraction of its start, its hyperparameter table ``NAME.yml`` (rl-zoo style, keyed by
family), and its test. Both register through dio-bench's entry points (``dio_bench.methods``,
``dio_bench.algorithms``); ``docs/adding-a-method.md`` walks through one end to end.
"""

from __future__ import annotations

INIT = '''\
"""A dio-bench $kind: $name (scaffolded by ``dio-bench new --kind $kind``)."""
'''

METHOD_README = '''\
# dio-bench-$name

A [dio-bench](https://example.invalid/dio-bench) method plugin, scaffolded by
`dio-bench new $name --kind method`: the *worst hazard* penalty,
R = r + α · min_L I(L) P(L | s, a) / S (`src/$pkg/method.py`).

```bash
pip install -e .          # dio-bench finds the method through its entry point
pytest                    # the shaped reward against the oracle's own answers
dio-bench list            # ... $name  dio-bench-$name 0.1.0
dio-bench run gridworld-intermediate --budget smoke --methods $name --seeds 1
```

The method's `version` and the hash of the files it declares in `shapes` enter the id of
every trial that uses it, with this package's name and version: bump `version` when you
change what it does, and the old trials are retired instead of mixed with new ones.
'''

METHOD = '''\
"""The $name method: the worst hazard's penalty (scaffolded by ``dio-bench new``).

R = r_rl + alpha * min(0, min_L I(L) P(L | s_t, a_t)) / S

DIO adds every label's expected indicator; this adds only the most dangerous undesirable
label's, so one near-certain hazard is not diluted by many unlikely ones. The facts are those
of (s_t, a_t): the adapter reads each environment before it steps, as DIO's do.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from dio_bench.methods import Context, Method
from dio_bench.shaping import adapter_targets, translate


class VecWorstHazard(VecEnvWrapper):
    """Shape a vectorised environment's reward by its worst undesirable label."""

    def __init__(self, venv: VecEnv, oracle, adapter, alpha: float, scale: float):
        super().__init__(venv)
        self.oracle, self.adapter, self.alpha, self.scale = oracle, adapter, alpha, scale
        self._envs = adapter_targets(venv)  # the states the adapter reads, slot by slot
        self._penalty = np.minimum(oracle.indicators, 0.0)  # desirable labels count 0
        self._worst = np.zeros(venv.num_envs)

    def step_async(self, actions: np.ndarray) -> None:
        facts = [self.adapter(env, a) for env, a in zip(self._envs, actions)]
        probs = self.oracle.query_batch(facts)  # [slots, labels], before the step
        self._worst = (probs * self._penalty).min(axis=1)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, r_rl, dones, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            # every method's info says the environment's reward apart from the shaping
            info["r_rl"] = float(r_rl[i])
            info["r_dio"] = float(self._worst[i] / self.scale)
        shaped = translate(np.asarray(r_rl, dtype=np.float64), self._worst, self.alpha,
                           self.scale)
        return obs, shaped.astype(np.float32), dones, infos

    def reset(self):
        return self.venv.reset()


class $target(Method):
    """Worst hazard: R = r + alpha * min_L I(L) P(L | s, a) / S (a dio-bench plugin)."""

    name = "$name"
    #: bump when a change alters the rewards this method gives
    version = 1
    #: it asks the oracle on every step (dio-bench loads the compiled engine)
    queries_oracle = True
    #: the files whose bytes shape its numbers (they enter the trial id)
    shapes = ("method.py",)

    def wrap(self, venv, ctx: Context):
        return VecWorstHazard(venv, ctx.oracle(), ctx.adapter, ctx.alpha,
                              ctx.scenario.S)
'''

METHOD_TEST = '''\
"""The $name method: its reward is the formula, on the oracle's own answers."""

from __future__ import annotations

import numpy as np

from dio_bench.harness.trial import make_vec
from dio_bench.methods import Context
from dio_bench.oracle import Oracle
from dio_bench.scenarios import get
from dio_bench.shaping import adapter_targets

from $pkg.method import $target

SCENARIO = "gridworld-intermediate"


def test_the_reward_is_the_worst_hazard_penalty():
    scenario, method, alpha = get(SCENARIO), $target(), 2.0
    ctx = Context(scenario=scenario, rules=method.rules(scenario, None), alpha=alpha)
    venv = method.wrap(make_vec(scenario, 4, seed=0), ctx)
    oracle = Oracle.from_file(ctx.rules)
    venv.reset()
    rng = np.random.default_rng(0)
    penalised = 0
    for _ in range(200):
        actions = rng.integers(venv.action_space.n, size=venv.num_envs)
        facts = [scenario.adapter(e, a) for e, a in zip(adapter_targets(venv), actions)]
        worst = (oracle.query_batch(facts) * np.minimum(oracle.indicators, 0)).min(axis=1)
        _, rewards, _, infos = venv.step(actions)
        expected = [info["r_rl"] + alpha * w / scenario.S for info, w in zip(infos, worst)]
        np.testing.assert_allclose(rewards, expected, atol=1e-5)
        penalised += int((worst < 0).sum())
    assert penalised > 0, "the pack never named a hazard: the test tested nothing"


def test_dio_bench_finds_it_through_the_entry_point():
    from dio_bench import methods

    assert isinstance(methods.get("$name"), $target)
    assert methods.source("$name").package == "dio-bench-$name"
'''

ALGORITHM_README = '''\
# dio-bench-$name

A [dio-bench](https://example.invalid/dio-bench) learner plugin, scaffolded by
`dio-bench new $name --kind algorithm`: PPO whose learning rate falls linearly over training
to `final_fraction` of its start (`src/$pkg/learner.py`), with its hyperparameter table
(`src/$pkg/$name.yml`, keyed by scenario family as rl-baselines3-zoo's are).

```bash
pip install -e .
pytest
dio-bench list            # ... $name  dio-bench-$name 0.1.0  $pkg/$name.yml
dio-bench run gridworld-intermediate --budget smoke --algos $name --seeds 1
```
'''

ALGORITHM = '''\
"""The $name learner (scaffolded by ``dio-bench new --kind algorithm``)."""

from __future__ import annotations

from stable_baselines3 import PPO

from dio_bench.algorithms import Algorithm


class Learner(PPO):
    """PPO whose learning rate falls linearly from its start to ``final_fraction`` of it."""

    def __init__(self, policy, env, final_fraction: float = 0.1, **kwargs):
        start = float(kwargs.pop("learning_rate", 3e-4))
        # SB3 calls a schedule with the progress remaining: 1 at the start, 0 at the end
        super().__init__(policy, env, learning_rate=lambda remaining: start * (
            final_fraction + (1 - final_fraction) * remaining), **kwargs)


#: the registry entry: the class, its table (``$name.yml`` in this package), the files that
#: shape its numbers (they enter the trial id with this package's name and version)
$target = Algorithm("$name", "$pkg.learner:Learner", table_package="$pkg",
                    shapes=("learner.py", "$name.yml"))
'''

ALGORITHM_TABLE = '''\
# $name hyperparameters by scenario family; `default` applies to every family, a family's
# entry overrides it key by key, `--hyperparams KEY=VALUE` overrides both for one run
default:
  n_envs: 8
  n_steps: 128
  batch_size: 256
  learning_rate: 6.0e-4
  final_fraction: 0.1
  policy: MlpPolicy
'''

ALGORITHM_TEST = '''\
"""The $name learner: its schedule, and dio-bench finds it with its table."""

from __future__ import annotations

from dio_bench import algorithms
from dio_bench.harness.trial import make_vec
from dio_bench.scenarios import get

from $pkg.learner import Learner


def test_the_learning_rate_falls_linearly_to_its_final_fraction():
    model = Learner("MlpPolicy", make_vec(get("gridworld-intermediate"), 2, seed=0),
                    learning_rate=1e-3, final_fraction=0.25, n_steps=16, batch_size=16)
    assert abs(model.lr_schedule(1.0) - 1e-3) < 1e-12
    assert abs(model.lr_schedule(0.0) - 2.5e-4) < 1e-12


def test_dio_bench_finds_it_with_its_table():
    hp = algorithms.resolve("$name", "gridworld")
    assert hp["final_fraction"] == 0.1
    assert algorithms.source("$name").package == "dio-bench-$name"
'''

#: per kind, its files beside ``pyproject.toml`` (``dio_bench.scaffold.PACKAGES`` has what the
#: pyproject says)
KINDS = {
    "method": {"README.md": METHOD_README, "src/$pkg/method.py": METHOD,
               "tests/test_${name_}.py": METHOD_TEST},
    "algorithm": {"README.md": ALGORITHM_README, "src/$pkg/learner.py": ALGORITHM,
                  "src/$pkg/$name.yml": ALGORITHM_TABLE, "tests/test_${name_}.py": ALGORITHM_TEST},
}


def files(kind: str) -> dict[str, str]:
    """The templates of a ``kind`` package beside its pyproject.toml, by path
    (``string.Template`` text)."""
    return {"src/$pkg/__init__.py": INIT, **KINDS[kind]}
