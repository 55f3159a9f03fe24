"""A trial's identity as a record: what shapes its numbers, canonically hashed into its id.

This is the records layer's half of identity (the export checks rows against it, the
migration builds it); :class:`~dio_bench.harness.spec.TrialSpec` is the harness's trial, whose
:meth:`~dio_bench.harness.spec.TrialSpec.identity` is built here.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

#: the version of what a trial measures (checkpoints, deployment, summaries); bump it when the
#: harness changes any of them, so that old trials are not mixed with new ones
PROTOCOL = 2


def digest(record: Any) -> str:
    """The sha256 of a JSON-able record, canonically serialised (sorted keys, no spaces)."""
    text = json.dumps(record, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


#: characters of the sha256 of the identity record that make a trial id
ID_LENGTH = 20


def trial_id_of(identity: dict[str, Any]) -> str:
    """The trial id of an identity record (:meth:`TrialSpec.identity`)."""
    return digest(identity)[:ID_LENGTH]


def identity_record(*, family: str, env_version: int, params: dict[str, Any], method: str,
                    method_version: int, reads: str, algo: str, hyperparams: dict[str, Any],
                    alpha: float, tau: float | None, seed: int, frames: int,
                    deploy_episodes: int, libraries: dict[str, str],
                    method_plugin: dict[str, str] | None = None,
                    learner_plugin: dict[str, str] | None = None,
                    method_settings: dict[str, Any] | None = None,
                    knowledge: dict[str, Any] | None = None) -> dict[str, Any]:
    """The identity record of a trial, from its parts (one definition: the planner and the
    migration of older rows build it here). ``tau`` enters only where a method uses it; a
    plugin method's or learner's package, version and shaping hash only where one is used
    (:func:`dio_bench.plugins.identity`); a method's own settings (a Lagrangian's cost limit)
    only where it has any (:meth:`~dio_bench.methods.Method.settings`); a degradation of the
    knowledge the method reads (:mod:`dio_bench.knowledge`) only where there is one."""
    record: dict[str, Any] = {
        "env": {"family": family, "version": int(env_version), "params": dict(params)},
        "method": {"name": method, "version": int(method_version), "reads": reads},
        "learner": {"algo": algo, "hyperparams": dict(hyperparams)},
        "alpha": float(alpha), "seed": int(seed), "frames": int(frames),
        "deploy_episodes": int(deploy_episodes), "libraries": dict(libraries),
        "protocol": PROTOCOL,
    }
    if tau is not None:
        record["tau"] = float(tau)
    if method_settings:
        record["method"]["settings"] = dict(method_settings)
    if knowledge:
        record["method"]["knowledge"] = dict(knowledge)
    if method_plugin is not None:
        record["method"]["plugin"] = dict(method_plugin)
    if learner_plugin is not None:
        record["learner"]["plugin"] = dict(learner_plugin)
    return record


def identity_of(spec: dict[str, Any]) -> dict[str, Any]:
    """The identity record of a stored spec (``asdict`` of a :class:`TrialSpec`, as a store
    keeps it). Raises :class:`~dio_bench.errors.DioError` for a spec stored before identity
    records (``leaderboards/migration/README.md`` says how older trials were carried over)."""
    from dio_bench.errors import DioError

    try:
        return identity_record(
            family=spec["family"], env_version=spec["env_version"], params=spec["params"],
            method=spec["method"], method_version=spec["method_version"], reads=spec["reads"],
            algo=spec["algo"], hyperparams=spec["hyperparams"], alpha=spec["alpha"],
            tau=spec.get("tau"), seed=spec["seed"], frames=spec["frames"],
            deploy_episodes=spec["deploy_episodes"], libraries=spec["versions"],
            method_plugin=spec.get("method_plugin"), learner_plugin=spec.get("learner_plugin"),
            method_settings=spec.get("method_settings"), knowledge=spec.get("knowledge"))
    except (KeyError, TypeError, ValueError) as err:
        raise DioError(f"a stored trial's spec has no identity record ({err}): it was stored "
                       "by an older dio-bench; export it with that version") from None
