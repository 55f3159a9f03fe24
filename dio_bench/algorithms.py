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
import inspect
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any, Mapping, Sequence

import yaml

from dio_bench.errors import DioError

#: keys of the table that are not keyword arguments of the learner
HARNESS_KEYS = ("n_envs", "policy")


@dataclass(frozen=True)
class Algorithm:
    """A learner: where its class lives, and whether it acts on discrete actions only."""

    name: str
    target: str  # "module:Class"
    #: the class that learns over a shield's allowed actions, if the algorithm has one
    masked_target: str | None = None

    def cls(self, masked: bool = False):
        module, _, attr = (self.masked_target if masked else self.target).partition(":")
        return getattr(importlib.import_module(module), attr)


ALGORITHMS: dict[str, Algorithm] = {
    "ppo": Algorithm("ppo", "stable_baselines3:PPO", "sb3_contrib:MaskablePPO"),
    "a2c": Algorithm("a2c", "stable_baselines3:A2C"),
    "dqn": Algorithm("dqn", "stable_baselines3:DQN"),
}


def get(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        raise DioError(f"unknown algorithm {name!r} (choose from {', '.join(ALGORITHMS)})")
    return ALGORITHMS[name]


@lru_cache(maxsize=None)
def table(name: str) -> dict[str, dict[str, Any]]:
    """The hyperparameter table of one algorithm (family -> settings)."""
    text = resources.files("dio_bench.hyperparams").joinpath(f"{name}.yml").read_text()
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


def validate(name: str, hp: Mapping[str, Any]) -> None:
    """Raise the one-line error for settings the learner does not take."""
    algo = get(name)
    allowed = set(inspect.signature(algo.cls().__init__).parameters) - {"self", "env"}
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


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["learning_rate=0.001", "policy_kwargs={net_arch: [32, 32]}"]`` -> a mapping; values
    are read as YAML (numbers, lists, mappings), anything else stays a string."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise DioError(f"--hyperparams takes KEY=VALUE, got {pair!r}")
        try:
            out[key.strip()] = yaml.safe_load(value) if value.strip() else value
        except yaml.YAMLError:
            raise DioError(f"--hyperparams {key.strip()}: cannot read value {value!r}") from None
    return out


def build(name: str, venv, hp: Mapping[str, Any], seed: int, masked: bool = False):
    """An untrained learner on ``venv`` with the resolved settings ``hp``."""
    kwargs = {k: v for k, v in hp.items() if k not in HARNESS_KEYS}
    try:
        return get(name).cls(masked)(hp.get("policy", "MlpPolicy"), venv, seed=seed,
                                     device="cpu", verbose=0, **kwargs)
    except (TypeError, ValueError, AssertionError) as err:
        # SB3 validates settings (e.g. batch_size against the rollout) with these
        raise DioError(f"{name} cannot be built with {dict(kwargs)}: {err}") from None
