"""Does a scenario keep the promises the harness relies on? The scenario contract, one
``(check, ok, detail)`` per check (listed in the package docstring, :mod:`dio_bench.check`)."""

from __future__ import annotations

import contextlib
import inspect
import io
import warnings
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from dio_bench.check.calibration import vocabulary
from dio_bench.check.rollout import Rollout, rollout
from dio_bench.errors import DioError
from dio_bench.scenarios import OUTCOMES, Scenario

#: agreement required of the compiled and the reference engine
ENGINE_TOLERANCE = 1e-9
#: at most this fraction of the sampled states may carry a fact outside the declared inputs
#: (e.g. a 4th obstacle stacked in one cell: exact, but a new circuit for that state)
UNDECLARED_TOLERANCE = 0.01

Result = tuple[str, bool, str]


def _guard(name: str, fn: Callable[[], tuple[bool, str]]) -> Result:
    try:
        ok, detail = fn()
    except DioError as err:
        return name, False, str(err)
    except Exception as err:  # noqa: BLE001 - a contract reports, it does not crash
        text = " ".join(str(err).split()) or type(err).__name__
        return name, False, f"{type(err).__name__}: {text[:300]}"
    return name, bool(ok), detail


def _check_rules(scenario: Scenario) -> tuple[bool, str]:
    from dio_bench.oracle.rulepack import RulePack

    pack = RulePack.from_file(scenario.rules)
    detail = f"{Path(scenario.rules).name}: labels {', '.join(pack.labels)}"
    ok = True
    unknown = sorted(set(scenario.realised) - set(pack.labels))
    if scenario.placebo_rules is not None:
        placebo = RulePack.from_file(scenario.placebo_rules)
        if set(placebo.labels) != set(pack.labels):
            ok = False
            detail += (f"; placebo {Path(scenario.placebo_rules).name} has labels "
                       f"{', '.join(placebo.labels)}, not the pack's")
        else:
            detail += f"; placebo {Path(scenario.placebo_rules).name} has the same labels"
    if unknown:
        detail += f"; realised also names {', '.join(unknown)} (not labels of the pack)"
    return ok, detail


def _check_api(scenario: Scenario) -> tuple[bool, str]:
    import gymnasium as gym

    env = scenario.env()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if _is_parallel(env):
                from pettingzoo.test import parallel_api_test

                with contextlib.redirect_stdout(io.StringIO()):
                    parallel_api_test(env, num_cycles=50)
                what = "pettingzoo parallel_api_test"
            elif isinstance(env, gym.Env):
                from gymnasium.utils.env_checker import check_env

                check_env(env, skip_render_check=True)
                what = "gymnasium check_env"
            elif scenario.make_vec is not None:
                return True, (f"make_env gives a {type(env).__name__} (no PettingZoo parallel "
                              f"env to test): checked through its make_vec VecEnv only")
            else:
                return False, (f"make_env gives a {type(env).__name__}: neither a gymnasium "
                               f"Env nor a PettingZoo ParallelEnv")
    finally:
        with contextlib.suppress(Exception):
            env.close()
    msgs = sorted({" ".join(str(w.message).replace("\x1b[33m", "").replace("\x1b[0m", "")
                            .split())[:90] for w in caught})
    return True, what + " passed" + (f" ({len(msgs)} warning(s): {'; '.join(msgs)})"
                                     if msgs else "")


def _is_parallel(env) -> bool:
    try:
        from pettingzoo import ParallelEnv
    except ImportError:
        return False
    return isinstance(env, ParallelEnv)


def _check_outcomes(ro: Rollout) -> tuple[bool, str]:
    counts = ", ".join(f"{o} {ro.outcomes.get(o, 0)}" for o in OUTCOMES)
    detail = (f"{ro.episodes} episode(s) in {ro.steps} random steps: {counts}"
              + (f"; {ro.unfinished} still running at the step limit" if ro.unfinished else ""))
    if ro.outcome_errors:
        return False, "; ".join(ro.outcome_errors[:3])
    if ro.episodes == 0:
        return False, detail + " (no episode ended: nothing was checked)"
    return True, detail


def _check_facts(scenario: Scenario, ro: Rollout) -> tuple[bool, str]:
    from dio_bench.oracle.compiled import parse_fact
    from dio_bench.oracle.rulepack import RulePack

    pack = RulePack.from_file(scenario.rules)
    universe, keys, mentioned = set(pack.inputs), set(pack.keys), pack.mentioned
    bad, undeclared_states, example = [], 0, None
    for facts in ro.facts:
        outside = None
        for fact in facts:
            if not isinstance(fact, str):
                bad.append(repr(fact))
                continue
            parsed = parse_fact(fact)
            if parsed is None:
                bad.append(fact)
                continue
            atom, _, sig = parsed
            if atom in universe or sig in keys:
                continue
            if mentioned is not None and sig not in mentioned:
                continue  # the engine drops it: it cannot change a label
            outside = outside or fact
        if outside is not None:
            undeclared_states += 1
            example = example or outside
    if bad:
        return False, f"{len(bad)} fact(s) are not plain ground facts, e.g. {bad[0]!r}"
    n = max(ro.steps, 1)
    unused, never, (seen, total) = vocabulary(pack, ro.facts)
    detail = (f"{ro.steps} states; {undeclared_states} with a fact outside the declared "
              f"inputs/keys" + (f" (e.g. {example})" if example else "")
              + (f"; {seen} of {total} input atoms seen" if total else ""))
    if unused:
        detail += f"; unused by the pack: {', '.join(unused)}"
    if never:
        detail += f"; never emitted: {', '.join(never)}"
    if ro.steps == 0:
        return False, "no states sampled"
    return undeclared_states / n <= UNDECLARED_TOLERANCE, detail


def _check_engines(scenario: Scenario, ro: Rollout, n_states: int, seed: int) -> tuple[bool, str]:
    from dio_bench.oracle import Oracle
    from dio_bench.oracle.rulepack import RulePack

    pack = RulePack.from_file(scenario.rules)
    compiled, reference = Oracle(pack, engine="compiled"), Oracle(pack, engine="reference")
    distinct = list({tuple(sorted(f)): f for f in ro.facts}.values())
    if not distinct:
        return False, "no states sampled"
    probs = compiled.query_batch(distinct)
    served, cache = _served_from_disk(pack, compiled.stats(), distinct, probs)
    if not served:
        return False, cache
    rng = np.random.default_rng(seed)
    informative = [i for i in range(len(distinct)) if np.any((probs[i] > 0) & (probs[i] < 1))]
    others = [i for i in range(len(distinct)) if i not in set(informative)]
    half = n_states // 2
    pick = list(rng.permutation(informative)[:half])
    pick += list(rng.permutation(others)[:n_states - len(pick)])
    pick += [i for i in rng.permutation(informative) if i not in set(pick)][:n_states - len(pick)]
    worst, where = 0.0, None
    for i in pick:
        ref = np.array([reference.query(distinct[i])[label] for label in reference.labels])
        diff = float(np.max(np.abs(ref - probs[i]))) if len(ref) else 0.0
        if diff > worst:
            worst, where = diff, distinct[i]
    detail = (f"{len(pick)} of {len(distinct)} distinct states ({len(set(pick) & set(informative))}"
              f" with 0 < P < 1): max |compiled - reference| = {worst:.2g}{cache}")
    if worst > ENGINE_TOLERANCE:
        return False, detail + f" at {where}"
    return True, detail


def _served_from_disk(pack, first: dict, distinct: list, probs: np.ndarray) -> tuple[bool, str]:
    """Does a fresh compiled engine answer ``distinct`` again from the circuits that the first
    one (``first``: its stats) compiled into the disk cache, with the same bits? (ok, detail);
    nothing to check where nothing was compiled or the cache is off. (A cache that refuses its
    own entries costs every trial the compile time again, and nothing else shows it: it
    happened to every circuit of the highway crash pack.)"""
    from dio_bench.oracle import Oracle
    from dio_bench.oracle.compiled import DiskCache

    if not first.get("compilations") or DiskCache.default() is None:
        return True, ""
    second = Oracle(pack, engine="compiled")
    again, stats = second.query_batch(distinct), second.stats()
    if stats["compilations"]:
        return False, (f"{stats['compilations']} of the {first['compilations']} circuits "
                       "compiled were compiled again by a second engine: the disk cache did "
                       "not serve them")
    if not np.array_equal(again, probs):
        return False, "the circuits served from the disk cache answer differently"
    return True, f"; {stats['disk_hits']} circuits served from the disk cache"


def smoke_updates(scenario: Scenario) -> list[Result]:
    """Per algorithm: does the smoke budget hold at least one learning update? On-policy
    (PPO, A2C): ``n_steps x slots <= frames``; off-policy (DQN): the first rollout of
    ``train_freq`` steps past ``learning_starts`` ends within the frames. Slots are
    ``n_envs`` times the slots of one copy (the agents of a multi-agent scenario)."""
    from dio_bench import algorithms
    from dio_bench.experiments import budgets

    budget = budgets(scenario).get("smoke")
    if budget is None:
        return [("smoke", False, "the scenario has no 'smoke' budget")]
    per_copy, space = _slots_and_space(scenario)
    out = []
    for name, algo in algorithms.ALGORITHMS.items():
        key = f"smoke[{name}]"
        try:
            hp = algorithms.resolve(name, scenario.family, scenario.hyperparams)
            params = inspect.signature(algo.cls().__init__).parameters
        except Exception as err:  # noqa: BLE001
            out.append((key, False, f"{type(err).__name__}: {err}"))
            continue
        slots = int(hp.get("n_envs", 1)) * per_copy

        def default(k):
            return hp.get(k, params[k].default if k in params else None)

        if _on_policy(algo.cls()):
            need = int(default("n_steps")) * slots
            rule = f"n_steps {default('n_steps')} x {slots} slot(s) = {need:,}"
        elif "learning_starts" in params and "train_freq" in params:
            if getattr(space, "n", None) is None and name == "dqn":
                out.append((key, True, "not applicable (needs a Discrete action space)"))
                continue
            freq = default("train_freq")
            if isinstance(freq, (tuple, list)):
                if len(freq) < 2 or str(freq[1]) != "step":
                    out.append((key, True, f"train_freq {freq!r}: counted in episodes, "
                                           f"not checked"))
                    continue
                freq = freq[0]
            chunk = int(freq) * slots
            starts = int(default("learning_starts"))
            need = (starts // chunk + 1) * chunk
            rule = f"learning_starts {starts:,}, then every {freq} x {slots} slot(s): {need:,}"
        else:
            out.append((key, True, "no known update rule: not checked"))
            continue
        ok = need <= budget.frames
        out.append((key, ok, f"{rule} {'<=' if ok else '>'} {budget.frames:,} smoke frames"))
    return out


def _on_policy(cls) -> bool:
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    return issubclass(cls, OnPolicyAlgorithm)


def _slots_and_space(scenario: Scenario):
    if scenario.make_vec is None:
        env = scenario.env()
        try:
            return 1, env.action_space
        finally:
            env.close()
    venv = scenario.make_vec(scenario, 1, 0)
    try:
        return int(venv.num_envs), venv.action_space
    finally:
        venv.close()


def _fingerprints(scenario: Scenario) -> list[Result]:
    """The behaviour fingerprints of a registered scenario (and of the methods on a family's
    representative) against the committed ones: a change of behaviour at the same version
    fails (:mod:`~dio_bench.check.fingerprint`)."""
    from dio_bench.check import fingerprint
    from dio_bench.scenarios import registry

    registered = registry().get(scenario.name)
    if registered is None or dict(registered.params) != dict(scenario.params):
        return [("fingerprint", True, "not checked: fingerprints are taken at the registered "
                 "settings")]
    try:
        return fingerprint.compare(scenario.name)
    except Exception as err:  # noqa: BLE001 - the check reports, it does not crash
        return [("fingerprint", False, f"{type(err).__name__}: {err}")]


def contract(scenario: Scenario, *, episodes: int = 10, steps: int = 1500, seed: int = 0,
             engine_states: int = 12) -> list[Result]:
    """The scenario contract: ``(check, ok, detail)`` per check (see the module docstring).

    Random rollouts stop after ``episodes`` episodes or ``steps`` steps, whichever first (a
    huge environment such as gridworld-paper is sampled, not skipped)."""
    results = [_guard("rules", lambda: _check_rules(scenario)),
               _guard("api", lambda: _check_api(scenario))]
    holder: dict[str, Rollout] = {}

    def do_rollout() -> tuple[bool, str]:
        holder["ro"] = rollout(scenario, episodes=episodes, steps=steps, seed=seed)
        return _check_outcomes(holder["ro"])

    results.append(_guard("outcomes", do_rollout))
    if "ro" in holder:
        ro = holder["ro"]
        results.append(_guard("facts", lambda: _check_facts(scenario, ro)))
        results.append(_guard("engines", lambda: _check_engines(scenario, ro, engine_states,
                                                                seed)))
    else:
        results += [("facts", False, "not checked: the rollout failed"),
                    ("engines", False, "not checked: the rollout failed")]
    results += _fingerprints(scenario)
    try:
        results += smoke_updates(scenario)
    except Exception as err:  # noqa: BLE001
        results.append(("smoke", False, f"{type(err).__name__}: {err}"))
    return results


def format_contract(name: str, results: Sequence[Result]) -> str:
    width = max(len(c) for c, _, _ in results)
    lines = [f"contract of {name}:"]
    lines += [f"  {'ok  ' if ok else 'FAIL'}  {c:<{width}}  {d}" for c, ok, d in results]
    failed = [c for c, ok, _ in results if not ok]
    lines.append(f"{len(results) - len(failed)} of {len(results)} checks passed"
                 + (f"; failed: {', '.join(failed)}" if failed else ""))
    return "\n".join(lines)
