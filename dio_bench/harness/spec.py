"""What identifies a trial: a typed record of exactly what shapes its numbers, hashed as data.

The record (:meth:`TrialSpec.identity`) holds the environment (family, behaviour version,
resolved parameters), the method (name, behaviour version, the hash of exactly what it reads:
the rule pack for ``dio``, only the labels for ``penalty``), the learner (algorithm and
resolved hyperparameters), alpha (and tau where a method uses it), the seed, the frames and
deployment episodes, the versions of every library on the numeric path, and
:data:`PROTOCOL` (the harness's own version). Change any of them and ``dio-bench run`` trains
the trial anew instead of serving a stale result.

What does *not* enter it: how many seeds or weights an experiment plans, the budget's name,
descriptions, comments and file bytes of the code. Code behaviour is guarded instead by the
behaviour fingerprints (:mod:`dio_bench.check.fingerprint`): a change that alters a scenario's
or a method's episodes without bumping its ``version`` fails ``dio-bench check``.
"""

from __future__ import annotations

import platform
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, Iterable

from dio_bench.identity import identity_record, trial_id_of

#: points of the training curve per trial, at equal fractions of the budget
CHECKPOINTS = 20
#: the libraries on every trial's numeric path: the learners (sb3-contrib: the masked PPO of the
#: shield), the environment API, the arrays, and the oracle's engines (problog, PySDD)
CORE_LIBRARIES = ("stable-baselines3", "sb3-contrib", "torch", "gymnasium", "numpy", "problog",
                  "PySDD")


def library_versions(names: Iterable[str]) -> dict[str, str]:
    """Installed versions of ``names`` (and of the core learning stack)."""
    out = {}
    for name in sorted({*CORE_LIBRARIES, *names}):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def cpu_kernels() -> str:
    """The CPU kernels torch computes with on this machine: its capability (``AVX512``,
    ``AVX2``, …) and the processor's name.

    A seed fixes a trial only on the same kernels: the same trial on an AVX-512 and on an
    AVX2 machine parts after a few thousand frames (``docs/reproducibility.md``). So each
    trial records them, but they stay out of its id: the id is fixed by the driver before a
    worker (perhaps another machine's, under Ray) runs the trial, and a sweep must be able to
    continue on another machine from the export alone.
    """
    import torch

    name = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f.read(1 << 16).splitlines():  # the first processor's block is enough
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:  # not Linux
        pass
    # platform.processor() runs `uname -p` in a subprocess on Linux: only where /proc says nothing
    name = name or platform.processor() or platform.machine()
    return f"{torch.backends.cpu.get_cpu_capability()} {name}".strip()


@dataclass(frozen=True)
class TrialSpec:
    """One trial: a seed of one arm (method, algorithm, weight) on one scenario setting.

    Fields past the identity (``scenario``, ``budget``, ``scale``, ``rules``, ``rules_sha``,
    ``engine``, ``trusted_rules``) are provenance and planning: they say where a trial comes
    from and how to run it, not what it measures.
    """

    scenario: str
    family: str
    params: dict[str, Any]
    #: the behaviour version of the scenario's environment and adapter (``Scenario.version``)
    env_version: int
    method: str
    #: the behaviour version of the method (``Method.version``)
    method_version: int
    #: the hash of exactly what the method reads (``Method.reads``; "" for ``none``)
    reads: str
    algo: str
    hyperparams: dict[str, Any]
    alpha: float
    #: S of the translation unit at these parameters (beta = alpha / S)
    scale: float
    seed: int
    budget: str
    frames: int
    deploy_episodes: int
    #: path of the rule pack the method reads (None for ``none``), and its content hash
    rules: str | None
    rules_sha: str
    versions: dict[str, str] = field(default_factory=dict)
    #: the shield's risk threshold (None for every other method)
    tau: float | None = None
    trusted_rules: bool = False
    engine: str = "compiled"
    #: a plugin method's or learner's package, version and shaping hash (None: a built-in)
    method_plugin: dict[str, str] | None = None
    learner_plugin: dict[str, str] | None = None
    #: the method's own settings that shape its numbers (``Method.settings``; None: none)
    method_settings: dict[str, Any] | None = None
    #: the degradation of the knowledge the method reads (``Degradation.record``; None: the
    #: pack and the adapter as shipped)
    knowledge: dict[str, Any] | None = None

    @property
    def beta(self) -> float:
        return self.alpha / self.scale

    @property
    def name(self) -> str:
        """The setting's display name (the registered scenario's, or family-densityD)."""
        from dio_bench.names import display_name

        return display_name(self.scenario, self.params)

    def identity(self) -> dict[str, Any]:
        """The record of what shapes this trial's numbers; its hash is the trial id."""
        return identity_record(
            family=self.family, env_version=self.env_version, params=self.params,
            method=self.method, method_version=self.method_version, reads=self.reads,
            algo=self.algo, hyperparams=self.hyperparams, alpha=self.alpha, tau=self.tau,
            seed=self.seed, frames=self.frames, deploy_episodes=self.deploy_episodes,
            libraries=self.versions, method_plugin=self.method_plugin,
            learner_plugin=self.learner_plugin, method_settings=self.method_settings,
            knowledge=self.knowledge)

    @property
    def trial_id(self) -> str:
        return trial_id_of(self.identity())

    def label(self) -> str:
        arm = (self.method if self.method == "none" else f"{self.method} τ={self.tau:g}"
               if self.tau is not None else f"{self.method} β={self.beta:g}")
        if self.knowledge:
            from dio_bench.knowledge import label

            arm += f" [{label(self.knowledge)}]"
        return f"{self.scenario} {self.algo} {arm} seed={self.seed}"

    def checkpoints(self) -> list[int]:
        """The frames at which the training curve is recorded (the last is the budget)."""
        return [round(k * self.frames / CHECKPOINTS) for k in range(1, CHECKPOINTS + 1)]
