"""Algorithms: stable-baselines3 learners and their hyperparameters, as data.

Each algorithm is one registry entry; its hyperparameters are one YAML table per algorithm in
``dio_bench/hyperparams/<algo>.yml``, keyed by scenario family (as rl-baselines3-zoo's
``hyperparams/``), with a ``default`` entry. Resolution order, later wins:

    table["default"] < scenario.hyperparams[algo] < table[family] < overrides (--hyperparams)

``n_envs`` (how many environment copies feed one learner) and ``policy`` sit in the same table;
the resolved mapping is hashed into every trial's id.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import Any, Mapping, Sequence

import yaml

from dio_bench.errors import DioError
from dio_bench.plugins import Registry

#: keys of the table that are not keyword arguments of the learner
HARNESS_KEYS = ("n_envs", "policy")


@dataclass(frozen=True)
class Algorithm:
    """A learner: where its class lives, and whether it acts on discrete actions only."""

    name: str
    target: str  # "module:Class"
    #: the class that learns over a shield's allowed actions, if the algorithm has one
    masked_target: str | None = None
    #: the classes a method may require instead ("module:Class" by the method's ``learner``:
    #: ``constrained`` for PPO-Lagrangian, ``logic-shield`` for PLPG)
    variants: Mapping[str, str] = field(default_factory=dict)
    #: the package whose ``<name>.yml`` is the hyperparameter table (a plugin's own)
    table_package: str = "dio_bench.hyperparams"
    #: files (beside the module that defines this entry) that shape a plugin learner's numbers
    shapes: tuple[str, ...] = ()

    def source_file(self) -> str:
        """The file of the module that defines the learner's class (where ``shapes`` are)."""
        spec = importlib.util.find_spec(self.target.partition(":")[0])
        return spec.origin if spec is not None and spec.origin else ""

    def cls(self, masked: bool = False, variant: str | None = None):
        """The learner class: its own, its masked one, or the ``variant`` a method needs."""
        if variant is not None and variant not in self.variants:
            having = [n for n, a in registry().items() if variant in a.variants]
            raise DioError(f"{self.name} has no {variant} learner (the methods that need one "
                           f"train with {', '.join(having) or 'no algorithm here'})")
        target = (self.variants[variant] if variant is not None
                  else self.masked_target if masked else self.target)
        module, _, attr = target.partition(":")
        return getattr(importlib.import_module(module), attr)


#: the built-in learners (registered through the ``dio_bench.algorithms`` entry points of
#: dio-bench's own package, as a plugin's are)
PPO = Algorithm("ppo", "stable_baselines3:PPO", "sb3_contrib:MaskablePPO",
                variants={"constrained": "dio_bench.lagrangian:PPOLagrangian",
                          "logic-shield": "dio_bench.logic_shield:PPOLogicShield"})
A2C = Algorithm("a2c", "stable_baselines3:A2C")
DQN = Algorithm("dqn", "stable_baselines3:DQN")
GROUP = "dio_bench.algorithms"
REGISTRY: Registry[Algorithm] = Registry(GROUP, Algorithm, lambda: [PPO, A2C, DQN], "algorithm")
#: every learner by name; one by name; where one comes from (:class:`~dio_bench.plugins.Source`)
registry, get, source = REGISTRY.all, REGISTRY.get, REGISTRY.source


def __getattr__(name: str) -> Any:  # ``ALGORITHMS``: the registry, as older code reads it
    if name == "ALGORITHMS":
        return registry()
    raise AttributeError(name)


@lru_cache(maxsize=None)
def table(name: str) -> dict[str, dict[str, Any]]:
    """The hyperparameter table of one algorithm (family -> settings)."""
    package = get(name).table_package
    try:
        text = resources.files(package).joinpath(f"{name}.yml").read_text()
    except (OSError, ModuleNotFoundError) as err:
        raise DioError(f"no hyperparameter table {name}.yml in {package} "
                       f"({type(err).__name__})") from None
    data = yaml.safe_load(text) or {}
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise DioError(f"hyperparams/{name}.yml: every entry must be a mapping of settings")
    return data


def settings(name: str, family: str, scenario_defaults: Mapping[str, Mapping[str, Any]] = {},
             overrides: Mapping[str, Any] = {}) -> dict[str, Any]:
    """The settings a trial of ``name`` on a scenario of ``family`` trains with, from the
    tables alone (no learner is imported: the report reads them too)."""
    get(name)
    t = table(name)
    return {**t.get("default", {}), **scenario_defaults.get(name, {}), **t.get(family, {}),
            **overrides}


def keywords(cls: type) -> set[str]:
    """The settings a learner class takes: its ``__init__``'s named parameters, and, where it
    passes ``**kwargs`` on (a plugin's subclass of an SB3 learner), its bases' too."""
    names: set[str] = set()
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        params = inspect.signature(vars(klass)["__init__"]).parameters.values()
        names |= {p.name for p in params if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            break
    return names - {"self", "env"}


def validate(name: str, hp: Mapping[str, Any]) -> None:
    """Raise the one-line error for settings the learner does not take."""
    allowed = keywords(get(name).cls())
    unknown = sorted(set(hp) - allowed - set(HARNESS_KEYS))
    if unknown:
        raise DioError(f"{name} has no hyperparameter {unknown[0]!r}")
    if not isinstance(hp.get("n_envs", 1), int) or hp.get("n_envs", 1) < 1:
        raise DioError(f"n_envs must be a whole number >= 1, got {hp.get('n_envs')!r}")


def resolve(name: str, family: str, scenario_defaults: Mapping[str, Mapping[str, Any]] = {},
            overrides: Mapping[str, Any] = {}) -> dict[str, Any]:
    """The validated settings a trial of ``name`` on a scenario of ``family`` trains with."""
    hp = settings(name, family, scenario_defaults, overrides)
    validate(name, hp)
    return hp


#: the longest ``--hyperparams`` value read, and the most items a value may hold
MAX_VALUE_CHARS = 4096
MAX_VALUE_ITEMS = 1000


def _plain(key: str, value: Any, budget: list[int]) -> Any:
    """``value`` if it is plain data a trial's record can hold (finite numbers, strings,
    booleans, None, and lists and mappings of them), else the one-line error naming ``key``:
    a value YAML reads as a date, bytes or a set would train a model whose record cannot be
    stored."""
    budget[0] -= 1
    if budget[0] < 0:
        raise DioError(f"--hyperparams {key}: more than {MAX_VALUE_ITEMS} items")
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        if abs(value) >= 2**63:
            raise DioError(f"--hyperparams {key}: {value} does not fit a 64-bit integer")
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise DioError(f"--hyperparams {key}: {value} is not a finite number")
        return value
    if isinstance(value, list):
        return [_plain(key, v, budget) for v in value]
    if isinstance(value, dict):
        return {str(_plain(key, k, budget)): _plain(key, v, budget) for k, v in value.items()}
    raise DioError(f"--hyperparams {key}: a {type(value).__name__} is not a setting (give "
                   "numbers, strings, lists or mappings)")


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["learning_rate=0.001", "policy_kwargs={net_arch: [32, 32]}"]`` -> a mapping; values
    are read as YAML (numbers, lists, mappings), anything else stays a string. Values are
    bounded (length, items, no YAML anchors or aliases) and must be plain data: refused at the
    flag, before anything trains."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise DioError(f"--hyperparams takes KEY=VALUE, got {pair!r}")
        if len(value) > MAX_VALUE_CHARS:
            raise DioError(f"--hyperparams {key}: a value of {len(value):,} characters is "
                           f"longer than {MAX_VALUE_CHARS:,}")
        if not value.strip():
            out[key] = value
            continue
        try:
            if any(isinstance(t, (yaml.AliasToken, yaml.AnchorToken))
                   for t in yaml.scan(value, Loader=yaml.SafeLoader)):
                raise DioError(f"--hyperparams {key}: YAML anchors and aliases are not read")
            loaded = yaml.safe_load(value)
        except yaml.YAMLError:
            raise DioError(f"--hyperparams {key}: cannot read value {value!r}") from None
        out[key] = _plain(key, loaded, [MAX_VALUE_ITEMS])
    return out


def build(name: str, venv, hp: Mapping[str, Any], seed: int, masked: bool = False,
          variant: str | None = None, **extra: Any):
    """An untrained learner on ``venv`` with the resolved settings ``hp`` (``masked``: its
    class that learns over allowed actions; ``variant``: the class a method needs, with the
    method's ``extra`` settings)."""
    kwargs = {k: v for k, v in hp.items() if k not in HARNESS_KEYS}
    try:
        learner = get(name).cls(masked, variant)
        return learner(hp.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", verbose=0,
                       **kwargs, **extra)
    except (TypeError, ValueError, AssertionError) as err:
        # SB3 validates settings (e.g. batch_size against the rollout) with these
        raise DioError(f"{name} cannot be built with {dict(kwargs)}: {err}") from None
