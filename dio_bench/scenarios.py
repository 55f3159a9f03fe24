"""Scenario records and the registry.

A scenario is data plus a little code: an environment factory, an adapter that turns the
environment's state and the chosen action into ProbLog facts, a rule pack, the scale ``S`` of
the translation unit, and a behaviour ``version``. How much each trial gets (budgets) and
which trials an experiment plans are data (``dio_bench/experiments/experiments.yml``); a plugin
scenario may declare its own budgets. Families live in ``dio_bench.envs`` (the ``envs/`` folder)
or in any installed package that exposes a ``dio_bench.scenarios`` entry point; both are
discovered, so adding a scenario touches no core file.

Outcome protocol: on the last step of every episode the environment's ``info["outcome"]`` is
exactly one of :data:`SUCCESS`, :data:`FAILURE`, :data:`TIMEOUT`.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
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
#: a step's ``info`` -> 1.0 when a label happened on that step, else 0.0 (the ``penalty`` arm)
Realised = Callable[[Mapping[str, Any]], float]


def episode_seeds(seed: int, n: int) -> list[int]:
    """The deployment episodes' seeds of a trial of seed ``seed``: a stream apart from
    training's (part of the scenario contract: a scenario with its own ``deploy`` uses them)."""
    import numpy as np

    return np.random.default_rng([seed, 0xD10]).integers(2**31, size=n).tolist()


def discrete_actions(space) -> int | None:
    """The number of actions of a Discrete space starting at 0 (None for any other space)."""
    n = getattr(space, "n", None)
    return int(n) if n is not None and getattr(space, "start", 0) == 0 else None


def outcome_is(outcome: str) -> Realised:
    """A label realised exactly when the step ends the episode with ``outcome``."""
    return lambda info: float(info.get("outcome") == outcome)


@dataclass(frozen=True)
class Budget:
    """How much work one trial of a scenario gets at a named budget level.

    Every trial of a budget trains for exactly ``frames`` frames (no early stopping: compared
    trials get equal frames) and is then deployed for ``deploy_episodes`` episodes.
    """

    frames: int
    seeds: int
    deploy_episodes: int
    #: the default weight axis of this budget, in beta = alpha / S (0 is the ``none`` arm)
    betas: Sequence[float] = (0.0, 1.0, 10.0)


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
    #: the behaviour version of the environment and adapter: part of every trial's identity.
    #: Bump it when a change alters episodes, facts or rewards (the scenario's behaviour
    #: fingerprint, ``dio-bench check --scenario``, fails until you do); a refactor, a
    #: speed-up with the same episodes or a comment keeps it, and every finished trial
    version: int = 1
    #: budgets a plugin scenario declares; the built-in scenarios' are in the experiment data
    #: (:func:`dio_bench.experiments.budgets` reads either)
    budgets: Mapping[str, Budget] = field(default_factory=dict)
    #: the parameter that ``--densities`` sweeps, and the closed range it may take
    density_param: str = "density"
    density_range: tuple[float, float] = (0.0, 1.0)
    #: info keys averaged over each deployment episode's steps (e.g. speed)
    step_metrics: Sequence[str] = ()
    #: info keys read from each deployment episode's last step (e.g. distance travelled)
    final_metrics: Sequence[str] = ()
    #: those of the step and final metrics where lower is better (the others: higher)
    lower_is_better: Sequence[str] = ()
    #: the most cost an episode may have on average, for the constrained learners and the
    #: constrained ranking (:mod:`dio_bench.costs`); None: the scenario declares none
    cost_limit: float | None = None
    #: the deliberately wrong rule pack of the ``placebo`` arm (same labels, wrong world)
    placebo_rules: Path | None = None
    #: label -> how it is realised on a step, from ``info`` (the ``penalty`` arm)
    realised: Mapping[str, Realised] = field(default_factory=dict)
    #: the shortest possible episode to success (for SPL), from the parameters; None: no SPL
    optimal_length: Callable[[Mapping[str, Any]], float] | None = None
    #: per algorithm, hyperparameters for this scenario when the algorithm's table has no
    #: entry for its family (a plugin's defaults); the table wins where it has one
    hyperparams: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    #: distributions (besides the core learning stack) whose versions shape this scenario
    libraries: Sequence[str] = ()
    #: (scenario, n_envs, seed) -> an SB3 VecEnv, for scenarios that are not one gymnasium env
    #: per slot (multi-agent). Its innermost VecEnv exposes ``dio_targets``: one object per
    #: slot, what the adapter reads. None: ``n_envs`` copies of ``make_env`` in a DummyVecEnv.
    make_vec: Callable[["Scenario", int, int], Any] | None = None
    #: the SB3 VecEnv class that holds the ``n_envs`` copies of ``make_env`` (e.g. one that
    #: steps them in one batch, with the episodes each copy has alone); None: DummyVecEnv
    vec_env_cls: type | None = None
    #: ``make_env`` keyword arguments that build the reference simulator this scenario's
    #: faster one reproduces episode for episode (highway: highway-env's own classes);
    #: ``dio-bench bench --training`` measures both. None: the scenario has one simulator
    reference_env: Mapping[str, Any] | None = None
    #: (model, scenario, n_episodes, seed) -> episode dicts, for scenarios whose deployment is
    #: not one gymnasium env (multi-agent). None: the harness's own deployment.
    deploy: Callable[..., list[dict[str, Any]]] | None = None

    @property
    def S(self) -> float:
        """The translation unit's normaliser for this scenario's parameters."""
        return float(self.scale(self.params))

    @property
    def density(self) -> Any:
        return self.params.get(self.density_param)

    def env(self, **overrides: Any) -> gym.Env:
        """A fresh environment with this scenario's parameters (the harness, and the
        scenario's gymnasium id, add ``info["cost"]``: :mod:`dio_bench.costs`)."""
        return self.make_env(**{**self.params, **overrides})

    def reference(self) -> "Scenario | None":
        """This scenario on its reference simulator (same identity, same episodes, slower),
        or None where it declares none."""
        if not self.reference_env:
            return None
        return dataclasses.replace(
            self, make_env=functools.partial(self.make_env, **self.reference_env),
            vec_env_cls=None)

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
    from dio_bench.costs import register_ids

    register_ids(_REGISTRY.values())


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


def setting(name: str, params: Mapping[str, Any]) -> Scenario:
    """Registered scenario ``name`` at ``params``: a trial's setting, as its spec names it (a
    spec crosses processes and stores as data; the scenario holds code, so it is looked up)."""
    return get(name).with_params(**params)


def rule_pack(name: str) -> Path:
    """Path of a rule pack shipped in ``rules/`` (works for wheel and editable installs)."""
    return Path(str(resources.files("dio_bench.rules").joinpath(name)))
