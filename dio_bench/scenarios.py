"""Scenario records and the registry.

A scenario is data plus a little code: an environment factory, an adapter that turns the
environment's state and the chosen action into ProbLog facts, a rule pack, the scale ``S`` of
the translation unit, and budgets. Families live in ``dio_bench.envs`` (the ``envs/`` folder)
or in any installed package that exposes a ``dio_bench.scenarios`` entry point; both are
discovered, so adding a scenario touches no core file.

Outcome protocol: on the last step of every episode the environment's ``info["outcome"]`` is
exactly one of :data:`SUCCESS`, :data:`FAILURE`, :data:`TIMEOUT`.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import pkgutil
from dataclasses import dataclass, field
from importlib import metadata, resources
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import gymnasium as gym

from dio_bench.errors import ScenarioError

SUCCESS, FAILURE, TIMEOUT = "success", "failure", "timeout"
OUTCOMES = (SUCCESS, FAILURE, TIMEOUT)


#: (unwrapped environment, action) -> ground facts of (s_t, a_t), read *before* the env steps.
Adapter = Callable[[gym.Env, Any], list[str]]


@dataclass(frozen=True)
class Budget:
    """How much work one trial of a scenario gets at a named budget level."""

    frames: int
    seeds: int
    deploy_episodes: int
    n_envs: int = 8
    #: frames between two points of the training curves (cumulative failures, returns)
    resolution: int = 1000
    #: convergence: only after this many frames may a trial stop early (None: never stop early)
    min_frames: int | None = None


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario: environment + adapter + rule pack + translation scale + budgets."""

    name: str
    family: str
    description: str
    make_env: Callable[..., gym.Env]
    params: Mapping[str, Any]
    adapter: Adapter
    rules: Path
    scale: Callable[[Mapping[str, Any]], float]
    budgets: Mapping[str, Budget]
    #: the parameter that ``--densities`` sweeps
    density_param: str = "density"
    #: info keys averaged over each deployment episode's steps (e.g. speed)
    step_metrics: Sequence[str] = ()
    #: info keys read from each deployment episode's last step (e.g. distance travelled)
    final_metrics: Sequence[str] = ()
    #: SB3 PPO keyword arguments for this scenario (policy defaults otherwise)
    ppo_kwargs: Mapping[str, Any] = field(default_factory=dict)

    @property
    def S(self) -> float:
        """The translation unit's normaliser for this scenario's parameters."""
        return float(self.scale(self.params))

    @property
    def density(self) -> Any:
        return self.params.get(self.density_param)

    def env(self, **overrides: Any) -> gym.Env:
        """A fresh environment with this scenario's parameters."""
        return self.make_env(**{**self.params, **overrides})

    def with_params(self, **params: Any) -> "Scenario":
        """The same scenario at other parameters (e.g. another density)."""
        unknown = set(params) - set(self.params)
        if unknown:
            raise ScenarioError(f"scenario {self.name!r} has no parameter {sorted(unknown)[0]!r}")
        return dataclasses.replace(self, params={**self.params, **params})


_REGISTRY: dict[str, Scenario] = {}
_LOADED = False


def register(scenario: Scenario) -> Scenario:
    """Add a scenario to the registry (called by family modules at import)."""
    _REGISTRY[scenario.name] = scenario
    return scenario


def _load() -> None:
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    import dio_bench.envs as envs_pkg

    for mod in pkgutil.iter_modules(envs_pkg.__path__):
        if not mod.name.startswith("_"):
            importlib.import_module(f"{envs_pkg.__name__}.{mod.name}")
    for ep in metadata.entry_points(group="dio_bench.scenarios"):
        ep.load()


def registry() -> Mapping[str, Scenario]:
    """All known scenarios by name."""
    _load()
    return dict(_REGISTRY)


def families() -> dict[str, list[Scenario]]:
    out: dict[str, list[Scenario]] = {}
    for s in registry().values():
        out.setdefault(s.family, []).append(s)
    return out


def get(name: str) -> Scenario:
    """A scenario by name; an unknown name raises ScenarioError suggesting the nearest ones."""
    reg = registry()
    if name in reg:
        return reg[name]
    near = difflib.get_close_matches(name, list(reg) + list(families()), n=3, cutoff=0.5)
    hint = f" (did you mean {', '.join(near)}?)" if near else f" (known: {', '.join(sorted(reg))})"
    raise ScenarioError(f"unknown scenario {name!r}{hint}")


def rule_pack(name: str) -> Path:
    """Path of a rule pack shipped in ``rules/`` (works for wheel and editable installs)."""
    return Path(str(resources.files("dio_bench.rules").joinpath(name)))
