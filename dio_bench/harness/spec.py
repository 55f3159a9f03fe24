"""What identifies a trial: everything that shapes its result, hashed into its id.

The id covers the scenario and its parameters, the method, the algorithm with its resolved
hyperparameters, alpha, the seed, the budget (frames, deployment episodes), the content hash of
the rule pack the method reads, the content hash of the scenario's code (environment and
adapter), the versions of the learning and environment libraries, and :data:`PROTOCOL`. Change
any of them and ``dio-bench run`` trains the trial anew instead of serving a stale result.
"""

from __future__ import annotations

import hashlib
import json
import platform
from dataclasses import asdict, dataclass, field
from importlib import metadata
from typing import Any, Iterable

#: the version of what a trial measures (checkpoints, deployment, summaries); bump it when the
#: harness changes any of them, so that old trials are not mixed with new ones
PROTOCOL = 2
#: points of the training curve per trial, at equal fractions of the budget
CHECKPOINTS = 20
#: the learning stack every trial depends on
CORE_LIBRARIES = ("stable-baselines3", "torch", "gymnasium", "numpy")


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


#: fields that do not shape a trial's result: kept for provenance, left out of the id
_NOT_IDENTITY = ("rules", "engine", "trusted_rules")
#: fields that only some methods use: they enter the id only when set (so adding one leaves
#: the ids of the trials that do not use it as they were)
_ONLY_WHEN_SET = ("tau",)


@dataclass(frozen=True)
class TrialSpec:
    """One trial: a seed of one arm (method, algorithm, weight) on one scenario setting."""

    scenario: str
    params: dict[str, Any]
    method: str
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
    source_sha: str
    versions: dict[str, str] = field(default_factory=dict)
    #: the shield's risk threshold (None for every other method)
    tau: float | None = None
    trusted_rules: bool = False
    engine: str = "compiled"

    @property
    def beta(self) -> float:
        return self.alpha / self.scale

    @property
    def trial_id(self) -> str:
        ident = {k: v for k, v in asdict(self).items() if k not in _NOT_IDENTITY
                 and not (k in _ONLY_WHEN_SET and v is None)}
        ident["protocol"] = PROTOCOL
        return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:20]

    def label(self) -> str:
        arm = (self.method if self.method == "none" else f"{self.method} τ={self.tau:g}"
               if self.tau is not None else f"{self.method} β={self.beta:g}")
        return f"{self.scenario} {self.algo} {arm} seed={self.seed}"

    def checkpoints(self) -> list[int]:
        """The frames at which the training curve is recorded (the last is the budget)."""
        return [round(k * self.frames / CHECKPOINTS) for k in range(1, CHECKPOINTS + 1)]
