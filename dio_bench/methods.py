"""Methods: how a trial uses the rules. One small class per method, one registry.

- ``none``: no shaping (the baseline; any method at alpha = 0 is this arm);
- ``dio``: the paper's translation unit with the scenario's rule pack (or ``--rules``);
- ``penalty`` (control): the label's *realised* indicator instead of its probability — the
  same expected shaping, without the knowledge;
- ``placebo`` (control): DIO's shaping from the scenario's deliberately wrong rule pack;
- ``potential``: potential-based shaping from the same oracle (policy-invariant);
- ``shield``: a probabilistic shield that removes actions riskier than tau.

A method says which rule pack it reads (:meth:`Method.rules`) and exactly what of it shapes
its numbers (:meth:`Method.reads`), wraps the vectorised environment (:meth:`Method.wrap`), and
may hook into the learner (:meth:`Method.attach`). Its ``version`` and what it reads enter
every trial's id; its behaviour fingerprint (:mod:`dio_bench.check.fingerprint`) says when a
change needs a new version. A method of your own is a subclass in your package, registered by
a ``dio_bench.methods`` entry point (:mod:`dio_bench.plugins`): no file here changes.
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from dio_bench.errors import DioError
from dio_bench.plugins import Registry
from dio_bench.scenarios import Scenario


@dataclass(frozen=True)
class Context:
    """What a method may use to change a trial's training environment."""

    scenario: Scenario
    rules: Path | None
    alpha: float
    gamma: float = 0.99
    tau: float | None = None
    trusted: bool = False
    #: the learner masks actions (a masking method on an algorithm that has a masked class)
    masked: bool = False
    #: the degradation of the knowledge (:class:`~dio_bench.knowledge.Degradation`; None: the
    #: pack and the adapter as shipped) and the trial's seed, which seeds its noise
    knowledge: Any = None
    seed: int = 0

    @cached_property
    def pack(self):
        """This trial's rule pack (:class:`~dio_bench.oracle.rulepack.RulePack`), loaded once
        as the trial allows (a pack that loads code or files only with ``--trust-rules``)."""
        from dio_bench.oracle.rulepack import RulePack

        return RulePack.from_file(self.rules, **({"trusted": True} if self.trusted else {}))

    def oracle(self):
        """The oracle of this trial's rule pack (:class:`~dio_bench.oracle.Oracle`), degraded
        where the trial's knowledge is."""
        from dio_bench.oracle import Oracle

        oracle = Oracle(self.pack)
        return oracle if self.knowledge is None else self.knowledge.oracle(oracle)

    @cached_property
    def adapter(self):
        """The scenario's adapter as this trial perceives through it (one per trial: a noisy
        sensor's generator runs on across queries). Methods read facts through this."""
        if self.knowledge is None:
            return self.scenario.adapter
        return self.knowledge.adapter(self.scenario.adapter, self.pack, self.seed)


class Method(ABC):
    """Base: what a method needs from the rules, and how it changes the reward."""

    name = ""
    #: the behaviour version: part of every trial's identity. Bump it when a change alters the
    #: rewards or actions the method gives (its fingerprint fails until you do)
    version = 1
    #: does it query the oracle during training (then the compiled engine is loaded)?
    queries_oracle = False
    #: does it use the weight axis (alpha / beta)? A method that does not (the shield) is
    #: planned once per tau instead
    weighted = True
    #: does it want a learner that masks actions (where the algorithm has one)?
    masking = False
    #: the threshold of a method planned per tau, when ``--tau`` is not given
    default_tau: float | None = None
    #: the learner variant it trains with (an ``Algorithm.variants`` key: ``constrained`` for
    #: PPO-Lagrangian, ``logic-shield`` for PLPG); None: the algorithm's own class
    learner: str | None = None
    #: the settings an arm may change, ``NAME:SETTING=VALUE`` (an axis of the method, as
    #: ``plpg:safety_weight=2``), with their bounds; each is an attribute of the method that
    #: :meth:`settings` reports, so it enters the trial id
    tunable: dict[str, tuple[float, float]] = {}

    def configured(self, text: str) -> "Method":
        """This method with the settings ``text`` (``SETTING=VALUE,…``) changed, named
        canonically (settings sorted, values at 12 digits); itself where every value is its
        default, so an arm that says its default is the default arm (the same trial)."""
        where = f"method {self.name}:{text}"
        if not self.tunable:
            raise DioError(f"{where}: {self.name} has no settings an arm may change")
        values: dict[str, float] = {}
        for part in text.split(","):
            key, sep, value = part.partition("=")
            if not sep or key not in self.tunable:
                raise DioError(f"{where}: give SETTING=VALUE with a setting of "
                               f"{', '.join(self.tunable)}")
            try:
                number = float(value)
            except ValueError:
                raise DioError(f"{where}: {value!r} is not a number") from None
            low, high = self.tunable[key]
            if not (math.isfinite(number) and low <= number <= high):
                raise DioError(f"{where}: {key} must be in [{low:g}, {high:g}]")
            values[key] = number
        changed = {k: v for k, v in sorted(values.items()) if v != getattr(self, k)}
        if not changed:
            return self
        method = copy.copy(self)
        for key, number in changed.items():
            setattr(method, key, number)
        method.name = f"{self.name}:" + ",".join(f"{k}={v:.12g}" for k, v in changed.items())
        return method

    def learner_settings(self) -> dict[str, Any]:
        """Keyword arguments of the learner variant (they enter the id through
        :meth:`settings`)."""
        return {}

    def settings(self, scenario: Scenario) -> dict[str, Any]:
        """This method's own settings on ``scenario`` that shape its numbers (they enter the
        trial id; none by default)."""
        return {}

    def rules(self, scenario: Scenario, override: Path | None) -> Path | None:
        """The rule pack this method reads (its content hash enters the trial id)."""
        return override or scenario.rules

    def reads(self, pack) -> str:
        """The hash of what this method reads of its rule pack (a
        :class:`~dio_bench.oracle.rulepack.RulePack`, None where it reads none): the whole
        pack by default. It enters the trial id, so it must cover exactly what shapes the
        numbers."""
        return pack.sha256 if pack is not None else ""

    @abstractmethod
    def wrap(self, venv, ctx: Context):
        """The training VecEnv: ``venv`` with this method's reward (and action) changes."""

    def attach(self, model, venv) -> None:
        """Hook into the learner once it is built (nothing by default)."""

    def summary(self, model) -> dict[str, Any]:
        """Figures of the trained learner this method adds to the trial's row (a Lagrangian's
        multiplier, say). None by default."""
        return {}

    def deployments(self, model) -> dict[str, Any]:
        """Further deployments besides the plain policy's, by name: ``choose(model, obs, envs)
        -> actions`` (the shield deploys the shielded system too). None by default."""
        return {}


class NoShaping(Method):
    """No shaping: the environment's reward alone (the baseline)."""

    name = "none"

    def rules(self, scenario, override):
        return None

    def wrap(self, venv, ctx):
        from dio_bench.shaping import VecRealisedPenalty

        # alpha 0 of the penalty wrapper: no shaping, but info carries r_rl like every arm's
        return VecRealisedPenalty(venv, {}, {}, 0.0, ctx.scenario.S)


class DIO(Method):
    """The paper's translation unit: R = r + alpha * sum_L P(L | s, a) I(L) / S."""

    name = "dio"
    queries_oracle = True

    def wrap(self, venv, ctx):
        from dio_bench.shaping import VecDIOReward

        return VecDIOReward(venv, ctx.oracle(), ctx.adapter, ctx.alpha, ctx.scenario.S)


def labels_digest(pack) -> str:
    """The hash of a pack's labels and indicators only (for a method that reads nothing of
    the rules' world model)."""
    from dio_bench.identity import digest

    return digest(sorted((str(k), float(v)) for k, v in pack.labels.items()))


class Penalty(Method):
    """Control: the realised label's indicator instead of its probability (no knowledge)."""

    name = "penalty"

    def reads(self, pack) -> str:
        """Only the labels and their indicators: the rules' world model never reaches it."""
        return labels_digest(pack)

    def wrap(self, venv, ctx):
        from dio_bench.oracle.rulepack import RulePack
        from dio_bench.shaping import VecRealisedPenalty

        pack = RulePack.from_file(ctx.rules, **({"trusted": True} if ctx.trusted else {}))
        return VecRealisedPenalty(venv, dict(pack.labels), dict(ctx.scenario.realised),
                                  ctx.alpha, ctx.scenario.S)


class Placebo(DIO):
    """Control: DIO's shaping from the scenario's deliberately wrong rule pack."""

    name = "placebo"

    def rules(self, scenario, override):
        if scenario.placebo_rules is None:
            raise DioError(f"scenario {scenario.name!r} ships no placebo rule pack")
        return scenario.placebo_rules


class Potential(Method):
    """F = gamma Phi(s') - Phi(s), Phi(s) = (alpha / S) max_a sum_L I(L) P(L | s, a)."""

    name = "potential"
    queries_oracle = True

    def wrap(self, venv, ctx):
        from dio_bench.shaping import VecPotentialShaping

        return VecPotentialShaping(venv, ctx.oracle(), ctx.adapter, ctx.alpha,
                                   ctx.scenario.S, ctx.gamma)


class ShieldMethod(Method):
    """Remove actions whose risk (undesirable labels' probability) exceeds tau."""

    name = "shield"
    queries_oracle = True
    weighted = False
    masking = True
    default_tau = 0.1

    def wrap(self, venv, ctx):
        from dio_bench.shaping import VecRealisedPenalty
        from dio_bench.shield import Shield, VecShield

        if ctx.tau is None or not 0 <= ctx.tau <= 1:
            raise DioError(f"the shield needs a threshold tau in [0, 1], got {ctx.tau}")
        # no reward change: the unshaped wrapper records r_rl, the shield acts on actions
        inner = VecRealisedPenalty(venv, {}, {}, 0.0, ctx.scenario.S)
        shield = Shield(ctx.oracle(), ctx.adapter, ctx.tau, venv.action_space.n)
        return VecShield(inner, shield, masking=ctx.masked)

    def attach(self, model, venv) -> None:
        from dio_bench.shield import VecShield, learn_from_executed

        if isinstance(venv, VecShield) and not venv.masking:
            learn_from_executed(model, venv)

    def deployments(self, model) -> dict[str, Any]:
        from dio_bench.shield import VecShield

        env = model.get_env()
        while not isinstance(env, VecShield):
            env = env.venv
        shield, masked = env.shield, env.masking

        def choose(model, obs, envs):
            risk = shield.risk([e.unwrapped for e in envs])
            if masked:
                return model.predict(obs, deterministic=True, action_masks=shield.masks(risk))[0]
            return shield.filter(model.predict(obs, deterministic=True)[0], risk)

        return {"shielded": choose}


class Lagrangian(Method):
    """PPO-Lagrangian: the realised cost (info["cost"]) kept under the scenario's limit."""

    name = "lagrangian"
    weighted = False
    learner = "constrained"
    #: dual ascent's step on lambda per rollout; (Kp, Ki, Kd) of the PID form, or None
    lambda_lr = 0.05
    pid: tuple[float, float, float] | None = None

    def rules(self, scenario, override):
        # the cost is the scenario's: its own pack says which labels are undesirable
        return scenario.rules

    def reads(self, pack) -> str:
        return labels_digest(pack)

    def settings(self, scenario):
        if scenario.cost_limit is None:
            raise DioError(f"scenario {scenario.name!r} declares no cost_limit: the "
                           f"{self.name} method constrains the episodic cost to it")
        return {"cost_limit": float(scenario.cost_limit), "lambda_lr": self.lambda_lr,
                **({"pid": list(self.pid)} if self.pid else {})}

    def multiplier(self, scenario):
        """A fresh lambda for a trial on ``scenario``, from the settings its id records."""
        from dio_bench.lagrangian import Multiplier

        settings = self.settings(scenario)
        return Multiplier(settings["cost_limit"], lr=settings["lambda_lr"], pid=self.pid)

    def wrap(self, venv, ctx):
        from dio_bench.lagrangian import VecConstraint

        return VecConstraint(venv, self.multiplier(ctx.scenario))

    def summary(self, model) -> dict[str, Any]:
        from dio_bench.lagrangian import constraint_of

        trace = constraint_of(model.get_env()).multiplier.trace
        return {"train_lambda_final": trace[-1] if trace else 0.0,
                "train_lambda_mean": float(sum(trace) / len(trace)) if trace else 0.0}


class LagrangianPID(Lagrangian):
    """PPO-Lagrangian with the PID multiplier of Stooke, Achiam & Abbeel (2020)."""

    name = "lagrangian-pid"
    pid = (0.1, 0.01, 0.01)


class DIOLagrangian(Lagrangian):
    """PPO-Lagrangian on the oracle's expected cost, sum_L P(L | s, a) [I(L) < 0]."""

    name = "dio-lagrangian"
    queries_oracle = True

    def rules(self, scenario, override):
        return override or scenario.rules

    def reads(self, pack) -> str:
        return pack.sha256

    def wrap(self, venv, ctx):
        from dio_bench.lagrangian import VecConstraint
        from dio_bench.shaping import adapter_targets

        multiplier = self.multiplier(ctx.scenario)
        oracle, adapter = ctx.oracle(), ctx.adapter
        bad = (oracle.indicators < 0).astype(float)

        def expected(envs, actions):
            return oracle.query_batch([adapter(e, a) for e, a in zip(envs, actions)]) @ bad

        return VecConstraint(venv, multiplier, expected, adapter_targets(venv))


class LogicShield(Method):
    """PLPG: act with pi+ = pi P(safe | s, a) / sum, a safety loss (Yang et al. 2023)."""

    name = "plpg"
    queries_oracle = True
    weighted = False
    learner = "logic-shield"
    #: the weight of the safety loss -log sum_a pi+(a | s) P(safe | s, a); an axis
    #: (``plpg:safety_weight=W``)
    safety_weight = 0.5
    tunable = {"safety_weight": (0.0, 100.0)}

    def learner_settings(self):
        return {"safety_weight": self.safety_weight}

    def settings(self, scenario):
        return self.learner_settings()

    def wrap(self, venv, ctx):
        from dio_bench.logic_shield import VecLogicShield
        from dio_bench.shaping import VecRealisedPenalty
        from dio_bench.shield import Shield

        # no reward change: the unshaped wrapper records r_rl; the learner weights actions
        inner = VecRealisedPenalty(venv, {}, {}, 0.0, ctx.scenario.S)
        shield = Shield(ctx.oracle(), ctx.adapter, 1.0, venv.action_space.n)
        return VecLogicShield(inner, shield)

    def deployments(self, model) -> dict[str, Any]:
        from dio_bench.logic_shield import VecLogicShield

        env = model.get_env()
        while not isinstance(env, VecLogicShield):
            env = env.venv

        def choose(model, obs, envs):
            p_safe = env.p_safe([e.unwrapped for e in envs])
            return model.predict(obs, deterministic=True, action_masks=p_safe)[0]

        return {"shielded": choose}


#: the built-in methods (registered through the ``dio_bench.methods`` entry points of
#: dio-bench's own package, as a plugin's are)
BUILTINS = (NoShaping, DIO, Penalty, Placebo, Potential, ShieldMethod, Lagrangian,
            LagrangianPID, DIOLagrangian, LogicShield)
GROUP = "dio_bench.methods"
REGISTRY: Registry[Method] = Registry(GROUP, Method, lambda: [cls() for cls in BUILTINS],
                                      "method")
#: every method by name
registry = REGISTRY.all


def get(name: str) -> Method:
    """A method by name; ``NAME:SETTING=VALUE,…``: that method with those of its
    :attr:`~Method.tunable` settings changed (:meth:`Method.configured`)."""
    base, sep, settings = name.partition(":")
    method = REGISTRY.get(base)
    return method.configured(settings) if sep else method


def source(name: str):
    """Where a method comes from (:class:`~dio_bench.plugins.Source`); a configured one, from
    where its method does."""
    return REGISTRY.source(name.partition(":")[0])


def describe() -> dict[str, Any]:
    return {name: (type(m).__doc__ or "").strip() for name, m in registry().items()}


def __getattr__(name: str) -> Any:  # ``METHODS``: the registry, as older code reads it
    if name == "METHODS":
        return registry()
    raise AttributeError(name)
