"""The Domain Informed Oracle: a rule pack that answers P(label | facts of s_t, a_t).

The oracle knows nothing about RL: facts in, label probabilities out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from dio_bench.errors import DioError
from dio_bench.oracle.bounded import Limits
from dio_bench.oracle.compiled import CompiledEngine, CompileLimitWarning
from dio_bench.oracle.reference import ReferenceEngine
from dio_bench.oracle.rulepack import RulePack

ENGINES = {"compiled": CompiledEngine, "reference": ReferenceEngine}

__all__ = ["Oracle", "RulePack", "ENGINES", "Limits", "CompileLimitWarning"]


class Oracle:
    """Answers the labels of a rule pack for lists of ProbLog facts.

    >>> oracle = Oracle.from_string("dio_label(wet, -1). 0.3::rain. wet :- rain. wet :- sprinkler.")
    >>> round(oracle.query(["0.5::sprinkler."])["wet"], 2)
    0.65
    """

    def __init__(self, pack: RulePack, engine: str = "compiled",
                 compile_limit_s: float | None = None, memory_limit_mb: int | None = None):
        """``compile_limit_s`` / ``memory_limit_mb``: the bound of every grounding and
        compilation (defaults: ``$DIO_BENCH_COMPILE_LIMIT_S``, ``$DIO_BENCH_COMPILE_MEMORY_MB``,
        else 30 s and 4096 MB; see :mod:`dio_bench.oracle.bounded`)."""
        if engine not in ENGINES:
            raise DioError(f"unknown oracle engine {engine!r} (choose from {', '.join(ENGINES)})")
        self.pack = pack
        self.limits = Limits.resolve(compile_limit_s, memory_limit_mb)
        self.engine = ENGINES[engine](pack, limits=self.limits)
        self._indicators = np.array(list(pack.labels.values()), dtype=np.float64)

    @classmethod
    def from_file(cls, path: str | Path, engine: str = "compiled", trusted: bool = False,
                  compile_limit_s: float | None = None,
                  memory_limit_mb: int | None = None) -> "Oracle":
        """Load and validate a rule pack file (errors name file and line). ``trusted=True``
        allows the pack to load code and do I/O (:mod:`dio_bench.oracle.safety`)."""
        limits = Limits.resolve(compile_limit_s, memory_limit_mb)
        return cls(RulePack.from_file(path, trusted=trusted, limits=limits), engine,
                   limits.seconds, limits.memory_mb)

    @classmethod
    def from_string(cls, text: str, engine: str = "compiled", source: str = "<string>",
                    trusted: bool = False, compile_limit_s: float | None = None,
                    memory_limit_mb: int | None = None,
                    include_dir: str | Path | None = None) -> "Oracle":
        limits = Limits.resolve(compile_limit_s, memory_limit_mb)
        pack = RulePack.from_string(text, source, trusted=trusted, include_dir=include_dir,
                                    limits=limits)
        return cls(pack, engine, limits.seconds, limits.memory_mb)

    @property
    def labels(self) -> dict[str, float]:
        """``{label: indicator}`` in declaration order."""
        return dict(self.pack.labels)

    @property
    def indicators(self) -> np.ndarray:
        return self._indicators.copy()

    def query(self, facts: Sequence[str]) -> dict[str, float]:
        """``{label: P(label | facts)}``, exact."""
        return dict(zip(self.pack.labels, map(float, self.engine.query(facts))))

    def query_batch(self, batch: Sequence[Sequence[str]]) -> np.ndarray:
        """``[len(batch), len(labels)]`` probabilities, columns in the order of :attr:`labels`."""
        return self.engine.query_batch(batch)

    def expected(self, facts: Sequence[str]) -> float:
        """r'_DIO = sum_L P(L | facts) * I(L)."""
        return float(self.engine.query(facts) @ self._indicators)

    def expected_batch(self, batch: Sequence[Sequence[str]]) -> np.ndarray:
        return self.engine.query_batch(batch) @ self._indicators

    def stats(self) -> dict[str, float]:
        """Engine counters (cache hits, compilations, fallbacks, time)."""
        return {"engine": self.engine.name, **self.engine.stats()}
