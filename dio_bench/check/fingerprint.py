"""Behaviour fingerprints: what guards a version number.

A trial's id names its scenario's and its method's behaviour *versions*, not their code's
bytes, so a comment, a refactor or a speed-up with the same episodes keeps every finished
trial. What keeps the versions honest is a fingerprint per scenario and per method: a short
rollout at fixed seeds whose observations, rewards, terminations, outcomes, emitted facts and
oracle answers (the scenario's pack and its placebo) are hashed; per method, the same rollout
through the method's wrapper at beta = 1 (its rewards and, for a shield, the actions it lets
through), on each family's representative scenario (the nightly's: a method is the same code
on every scenario, and what a scenario adds to it, its pack and realised labels, is in the
scenario's own fingerprint). The hashes are committed in ``fingerprints.json`` beside this
module with the version they were taken at. ``dio-bench check --scenario S`` recomputes them:
a hash that changed while its version did not fails, naming the scenario or method and "bump
its version".

Floats are hashed rounded to :data:`DECIMALS` decimals, so a change of summation order in the
last bits is not a change of behaviour; anything visible at 1e-9 is.

This module reads only the parts of dio-bench that every version since the first committed
trial has (``scenarios.get``, ``harness.trial.make_vec``, ``shaping.adapter_targets``,
``Oracle.from_file``/``query_batch``, ``methods.get(...).wrap``), so the same function can
fingerprint an older checkout (``python -m dio_bench.check.fingerprint`` with that checkout's
package first on the path): that is how committed trials were verified when their ids moved to
identity records (``leaderboards/migration/README.md``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

#: rollout length (steps of every env copy), env copies and seed of every fingerprint
STEPS = 96
N_ENVS = 2
SEED = 0
#: decimals kept of every float hashed
DECIMALS = 9
#: the committed fingerprints
FILE = Path(__file__).with_name("fingerprints.json")


class _Hasher:
    def __init__(self) -> None:
        self._h = hashlib.sha256()

    def floats(self, values: Any) -> None:
        arr = np.round(np.asarray(values, dtype=np.float64), DECIMALS) + 0.0  # no -0.0
        self._h.update(np.ascontiguousarray(arr).tobytes())

    def text(self, value: Any) -> None:
        self._h.update(json.dumps(value, sort_keys=True, default=str).encode())

    def hexdigest(self) -> str:
        return self._h.hexdigest()[:16]


def _actions(rng: np.random.Generator, venv) -> np.ndarray:
    return rng.integers(0, venv.action_space.n, size=venv.num_envs)


#: what a method's wrapper adds to a step's info (its shaping term, a potential's Phi)
_METHOD_INFO = ("r_dio", "phi")
#: what the later methods' wrappers add, hashed only where a step has it (so that the hashes
#: of the methods recorded before them stay what they were): a Lagrangian's step cost, the
#: logic shield's P(safe) of the action taken
_OPTIONAL_INFO = ("constraint_cost", "p_safe")


def _step_record(h: _Hasher, obs, rewards, dones, infos) -> None:
    h.floats(obs)
    h.floats(rewards)
    h.text([bool(d) for d in dones])
    h.text([info.get("outcome") if d else None for d, info in zip(dones, infos)])
    h.floats([[info.get(k, 0.0) for k in _METHOD_INFO] for info in infos])
    h.floats([info[k] for info in infos for k in _OPTIONAL_INFO if k in info])


def _scenario(name: str, like: tuple[str, dict[str, Any]] | None = None):
    """The registered scenario ``name``; where this version of dio-bench does not register it,
    and ``like`` = (family, params) is given, that family's first scenario at those params
    (a setting registered later, of a family whose code this version has)."""
    from dio_bench.scenarios import families, get, registry

    if name in registry() or like is None:
        return get(name)
    family, params = like
    return families()[family][0].with_params(**params)


def scenario_fingerprint(name: str, steps: int = STEPS,
                         like: tuple[str, dict[str, Any]] | None = None) -> str:
    """The fingerprint of a scenario's environment, adapter and oracle answers."""
    from dio_bench.harness.trial import make_vec
    from dio_bench.oracle import Oracle
    from dio_bench.shaping import adapter_targets

    scenario = _scenario(name, like)
    packs = [scenario.rules] + ([scenario.placebo_rules]
                                if getattr(scenario, "placebo_rules", None) else [])
    oracles = [Oracle.from_file(p) for p in packs]
    venv = make_vec(scenario, N_ENVS, SEED)
    targets = adapter_targets(venv)
    rng = np.random.default_rng(SEED)
    h = _Hasher()
    h.floats(venv.reset())
    for _ in range(steps):
        actions = _actions(rng, venv)
        facts = [scenario.adapter(t, a) for t, a in zip(targets, actions)]
        h.text(facts)
        for oracle in oracles:
            h.floats(oracle.query_batch(facts))
        _step_record(h, *venv.step(actions))
    venv.close()
    return h.hexdigest()


#: the shield's threshold in every fingerprint (its default since the shield exists)
TAU = 0.1


def _wrap(venv, scenario, method, alpha: float):
    """The method's training wrapper, called as this version of dio-bench calls it: with a
    Context of the fields it has, or (before Contexts) with the scenario, pack and alpha."""
    from dio_bench import methods

    rules = method.rules(scenario, None)
    if not hasattr(methods, "Context"):
        return method.wrap(venv, scenario, rules, alpha)
    wanted = {"scenario": scenario, "rules": rules, "alpha": alpha, "gamma": 0.99,
              "tau": TAU, "trusted": False, "masked": False}
    names = {f.name for f in dataclasses.fields(methods.Context)}
    return method.wrap(venv, methods.Context(**{k: v for k, v in wanted.items() if k in names}))


def method_fingerprint(name: str, method_name: str, steps: int = STEPS,
                       like: tuple[str, dict[str, Any]] | None = None) -> str:
    """The fingerprint of a method on a scenario: the scenario's rollout through the method's
    training wrapper at beta = 1 (its shaped rewards, and the actions a shield lets through,
    at tau = :data:`TAU`)."""
    from dio_bench import methods
    from dio_bench.harness.trial import make_vec

    scenario = _scenario(name, like)
    method = methods.get(method_name)
    venv = _wrap(make_vec(scenario, N_ENVS, SEED), scenario, method, float(scenario.S))
    rng = np.random.default_rng(SEED)
    h = _Hasher()
    h.floats(venv.reset())
    for _ in range(steps):
        _step_record(h, *venv.step(_actions(rng, venv)))
    venv.close()
    return h.hexdigest()


def applicable_methods(name: str) -> list[str]:
    """The registered methods that can run on a scenario (``placebo`` needs its pack)."""
    from dio_bench import methods
    from dio_bench.scenarios import get

    scenario = get(name)
    out = []
    # (older versions of dio-bench have a METHODS mapping, newer ones a registry)
    for m in (methods.registry() if hasattr(methods, "registry") else methods.METHODS):
        try:
            method = methods.get(m)
            method.rules(scenario, None)
            if hasattr(method, "settings"):  # (older versions of dio-bench have none)
                method.settings(scenario)
        except Exception:  # e.g. no placebo pack, no cost limit: the method cannot run here
            continue
        out.append(m)
    return out


def compute(name: str, method_names: list[str] | None = None,
            like: tuple[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """A scenario's fingerprints now: the scenario's and each applicable method's."""
    return {"env": scenario_fingerprint(name, like=like),
            "methods": {m: method_fingerprint(name, m, like=like)
                        for m in (method_names if method_names is not None
                                  else applicable_methods(name))}}


# ---------------------------------------------------------------------- the committed file
def committed() -> dict[str, Any]:
    """The committed fingerprints (empty where there is no file)."""
    try:
        return json.loads(FILE.read_text())
    except FileNotFoundError:
        return {}


def fingerprinted_methods(name: str) -> list[str]:
    """The methods fingerprinted on ``name``: every applicable one on a family's
    representative scenario, none elsewhere."""
    from dio_bench.experiments import representatives

    if name not in {s.name for s in representatives()}:
        return []
    return applicable_methods(name)


def record(name: str) -> dict[str, Any]:
    """A scenario's fingerprint entry now: hashes with the versions they were taken at."""
    from dio_bench import methods
    from dio_bench.scenarios import get

    now = compute(name, fingerprinted_methods(name))
    return {"version": get(name).version, "env": now["env"],
            "methods": {m: {"version": methods.get(m).version, "hash": h}
                        for m, h in now["methods"].items()}}


def compare(name: str) -> list[tuple[str, bool, str]]:
    """(check, ok, detail) for a scenario's fingerprints against the committed ones. A hash
    that changed at the same version fails; a new version (or a scenario never recorded)
    passes with a note that its fingerprint is to be recorded."""
    known = committed().get(name)
    now = record(name)
    if known is None:
        return [("fingerprint", True, f"no fingerprint recorded for {name!r}: record it with "
                 f"dio-bench check --scenario {name} --record-fingerprint")]
    out = [_one(f"fingerprint[{name}]", known.get("version"), known.get("env"),
                now["version"], now["env"], f"scenario {name!r}")]
    if known.get("env") != now["env"]:
        # a method's rollout runs on the scenario: its fingerprint moved with the scenario's,
        # and says nothing of the method until the scenario's is recorded again
        return out + [(f"fingerprint[{name}:*]", True, "methods not judged: the scenario's "
                       "own fingerprint changed")] * bool(now["methods"])
    for m, entry in now["methods"].items():
        old = known.get("methods", {}).get(m, {})
        out.append(_one(f"fingerprint[{name}:{m}]", old.get("version"), old.get("hash"),
                        entry["version"], entry["hash"], f"method {m!r} on {name!r}"))
    return out


def _one(check: str, old_version, old_hash, version, new_hash, what: str):
    if old_hash is None:
        return check, True, f"{what}: no fingerprint recorded yet ({new_hash})"
    if old_hash == new_hash:
        return check, True, f"{what}: {new_hash} at version {version}"
    if old_version == version:
        return check, False, (f"{what} behaves differently at the same version {version} "
                              f"(fingerprint {old_hash} -> {new_hash}): bump its version, or "
                              "undo the change")
    return check, True, (f"{what}: version {old_version} -> {version}, new fingerprint "
                         f"{new_hash} (record it with --record-fingerprint)")


def write(names: list[str]) -> dict[str, Any]:
    """Record the fingerprints of ``names`` in :data:`FILE` (the others are kept)."""
    data = committed()
    for name in names:
        data[name] = record(name)
    text = json.dumps(dict(sorted(data.items())), indent=1, sort_keys=True) + "\n"
    FILE.write_text(text)
    return data


def main(argv: list[str]) -> int:
    """``python -m dio_bench.check.fingerprint SCENARIO [METHOD...] [--like FAMILY PARAMS]``:
    print the JSON of the scenario's fingerprints computed by the dio-bench found first on the
    path (for verifying an older checkout against today's). ``--like``: where that version
    does not register SCENARIO, the family's first scenario at PARAMS (a JSON mapping)."""
    import dio_bench

    like = None
    if "--like" in argv:
        i = argv.index("--like")
        like = (argv[i + 1], json.loads(argv[i + 2]))
        argv = argv[:i] + argv[i + 3:]
    name, methods = argv[0], argv[1:]
    print(json.dumps({**compute(name, methods, like),
                      "package": str(Path(dio_bench.__file__).parent)}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
