"""Seeded random rollouts of a scenario: the facts the adapter emitted, the steps' ``info``,
the labels realised and (with an oracle) the probabilities the pack gave them. Both checks
(the contract and the calibration) read one."""

from __future__ import annotations

import copy
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from dio_bench.errors import DioError
from dio_bench.scenarios import OUTCOMES, Scenario, discrete_actions


@dataclass
class Rollout:
    """What random rollouts of a scenario saw, one entry per agent step.

    ``facts[i]`` are the adapter's facts of (s_t, a_t) of step i (read before the step),
    ``infos[i]`` that step's ``info``; ``probs[label][i]`` the oracle's P(label) for it (when
    an oracle was given) and ``realised[label][i]`` 1.0 when the label happened on the step
    (for every label the scenario can realise).
    """

    scenario: str
    seed: int
    facts: list[list[str]] = field(default_factory=list)
    infos: list[dict[str, Any]] = field(default_factory=list)
    probs: dict[str, np.ndarray] = field(default_factory=dict)
    realised: dict[str, np.ndarray] = field(default_factory=dict)
    #: episodes that ended (for a multi-agent scenario: agent episodes)
    episodes: int = 0
    outcomes: Counter = field(default_factory=Counter)
    #: violations of the outcome protocol, as sentences (at most a few are kept)
    outcome_errors: list[str] = field(default_factory=list)
    #: episodes still running when the step limit stopped the rollout
    unfinished: int = 0
    #: ``every_action[i][a]``: the adapter's facts of (s_t, a) for every action a of step i
    #: (Discrete action spaces, when asked for: what a potential or a shield reads)
    every_action: list[list[list[str]]] = field(default_factory=list)
    #: per step, Phi(s_t) = max_a sum_L I(L) P(L | s_t, a) in units of alpha / S (with an
    #: oracle and ``every_action``): what the ``potential`` method shapes with
    potential: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return len(self.facts)


def _policy(space, rng: np.random.Generator, action_probs: Sequence[float] | None):
    """A seeded random policy: uniform over a Discrete space (or ``action_probs``), else the
    space's own (seeded) sampler."""
    n = discrete_actions(space)
    if n is not None:
        if action_probs is not None:
            if len(action_probs) != n:
                raise DioError(f"action_probs has {len(action_probs)} entries, the action "
                               f"space {n} actions")
            return lambda: int(rng.choice(n, p=action_probs))
        return lambda: int(rng.integers(n))
    if action_probs is not None:
        raise DioError("action_probs needs a Discrete action space")
    space.seed(int(rng.integers(2**31)))
    return space.sample


def _outcome_step(ro: Rollout, info: Mapping[str, Any], last: bool, where: str) -> None:
    outcome = info.get("outcome")
    if last:
        if outcome not in OUTCOMES:
            _violation(ro, f"{where}: the last step has info['outcome'] = {outcome!r}, not one "
                           f"of {', '.join(OUTCOMES)}")
        else:
            ro.outcomes[outcome] += 1
    elif outcome is not None:
        _violation(ro, f"{where}: info['outcome'] = {outcome!r} on a step that did not end "
                       f"the episode")


def _violation(ro: Rollout, text: str) -> None:
    if len(ro.outcome_errors) < 5:
        ro.outcome_errors.append(text)


def rollout(scenario: Scenario, oracle=None, *, episodes: int | None = None,
            steps: int | None = None, seed: int = 0,
            action_probs: Sequence[float] | None = None, every_action: bool = False) -> Rollout:
    """Random rollouts of ``scenario`` until ``episodes`` episodes ended or ``steps`` steps
    were taken (whichever comes first; at least one must be given).

    Single-env scenarios: episode k is ``env.reset(seed=seed + k)``; actions come from
    ``numpy.random.default_rng(seed)`` (uniform, or ``action_probs`` over a Discrete space).
    Scenarios with a ``make_vec`` hook (multi-agent) run one copy of their VecEnv, seeded
    ``seed``, every slot with its own random action; idle slots (``info["active"]`` false)
    are not steps. ``oracle``: fills :attr:`Rollout.probs` (one batched query at the end).
    ``every_action``: also records the facts of every action in each state, and with an oracle
    :attr:`Rollout.potential` (Discrete action spaces; others are left without); the actions
    taken are the same either way.
    """
    if episodes is None and steps is None:
        raise DioError("a rollout needs a number of episodes or of steps")
    ro = Rollout(scenario=scenario.name, seed=seed)
    rng = np.random.default_rng(seed)
    if scenario.make_vec is None:
        _rollout_env(scenario, ro, rng, episodes, steps, action_probs, every_action)
    else:
        _rollout_vec(scenario, ro, rng, episodes, steps, action_probs, every_action)
    for label, fn in scenario.realised.items():
        ro.realised[label] = np.array([float(fn(info)) for info in ro.infos], dtype=np.float64)
    if oracle is not None:
        probs = (oracle.query_batch(ro.facts) if ro.facts
                 else np.zeros((0, len(oracle.labels))))
        ro.probs = {label: np.asarray(probs[:, k], dtype=np.float64)
                    for k, label in enumerate(oracle.labels)}
        if ro.every_action:
            n = len(ro.every_action[0])
            # here, not at the top: shaping imports stable-baselines3, which a rule-pack
            # check without a potential profile does not need
            from dio_bench.shaping import best_action_value

            p = oracle.query_batch([f for step in ro.every_action for f in step])
            ro.potential = best_action_value(p.reshape(ro.steps, n, -1), oracle.indicators)
    return ro


def _actions(space, every_action: bool) -> range | None:
    """The actions to read facts for in every state (None: only the one taken; an action
    space that is not Discrete has no "every action")."""
    n = discrete_actions(space)
    return range(n) if every_action and n is not None else None


def _rollout_env(scenario, ro, rng, episodes, steps, action_probs, every_action) -> None:
    from dio_bench.knowledge import observe

    env = scenario.env()
    try:
        act = _policy(env.action_space, rng, action_probs)
        every = _actions(env.action_space, every_action)
        env.reset(seed=ro.seed)
        start = True
        running = True
        while (episodes is None or ro.episodes < episodes) and (steps is None or ro.steps < steps):
            # an adapter with a memory (a delayed sensor) is told each state reached
            observe(scenario.adapter, [env.unwrapped], [start], env.action_space)
            start = False
            action = act()
            ro.facts.append(list(scenario.adapter(env.unwrapped, action)))
            if every is not None:
                ro.every_action.append([list(scenario.adapter(env.unwrapped, a)) for a in every])
            _, _, terminated, truncated, info = env.step(action)
            info = dict(info)
            ro.infos.append(info)
            last = bool(terminated or truncated)
            _outcome_step(ro, info, last, f"episode {ro.episodes} step {ro.steps}")
            running = not last
            if last:
                ro.episodes += 1
                if episodes is None or ro.episodes < episodes:
                    env.reset(seed=ro.seed + ro.episodes)
                    start = running = True
        ro.unfinished = int(running and steps is not None and ro.steps >= steps)
    finally:
        env.close()


def _rollout_vec(scenario, ro, rng, episodes, steps, action_probs, every_action) -> None:
    from dio_bench.harness.trial import make_vec
    from dio_bench.knowledge import observe
    from dio_bench.shaping import adapter_targets

    venv = make_vec(scenario, 1, ro.seed)
    try:
        targets = adapter_targets(venv)
        act = _policy(venv.action_space, rng, action_probs)
        every = _actions(venv.action_space, every_action)
        venv.reset()
        starts = np.ones(venv.num_envs, dtype=bool)
        running = np.zeros(venv.num_envs, dtype=bool)
        while (episodes is None or ro.episodes < episodes) and (steps is None or ro.steps < steps):
            observe(scenario.adapter, targets, starts, venv.action_space)
            actions = np.array([act() for _ in range(venv.num_envs)])
            facts = [list(scenario.adapter(t, a)) for t, a in zip(targets, actions)]
            alts = ([[list(scenario.adapter(t, a)) for a in every] for t in targets]
                    if every is not None else None)
            _, _, dones, infos = venv.step(actions)
            starts = dones  # a slot that is done was reset
            for k, info in enumerate(infos):
                if not info.get("active", True):
                    continue
                info = {key: v for key, v in info.items() if key != "terminal_observation"}
                ro.facts.append(facts[k])
                if alts is not None:
                    ro.every_action.append(alts[k])
                ro.infos.append(info)
                _outcome_step(ro, info, bool(dones[k]), f"slot {k} step {ro.steps}")
                running[k] = not dones[k]
                ro.episodes += int(dones[k])
        ro.unfinished = int(running.sum())
    finally:
        venv.close()


def stepped_frequency(env, action, realised: Callable[[Mapping[str, Any]], float], n: int,
                      seed: int = 0) -> float:
    """How often ``realised(info)`` holds when ``n`` deep copies of ``env`` (each with its own
    generator ``numpy.random.default_rng(seed + i)`` as ``unwrapped.np_random``) take one step
    with ``action``: the environment's own answer to P(label | s_t, a_t), to compare with the
    oracle's (the environment's randomness must come from ``unwrapped.np_random``)."""
    hits = 0.0
    for i in range(n):
        c = copy.deepcopy(env)
        c.unwrapped.np_random = np.random.default_rng(seed + i)
        _, _, _, _, info = c.step(action)
        hits += float(realised(info))
    return hits / n
