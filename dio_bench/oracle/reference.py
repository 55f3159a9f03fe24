"""Reference engine: the program is rebuilt and solved by ProbLog (SDD) for every query.

Slow (milliseconds a query: parsing and grounding dominate) but obviously right; the compiled
engine is tested against it. ProbLog runs in a bounded worker process
(:mod:`dio_bench.oracle.bounded`): a query past the time or memory limit is a
:class:`~dio_bench.errors.RulePackError`, never a hang.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dio_bench.errors import RulePackError
from dio_bench.oracle import bounded
from dio_bench.oracle.bounded import LimitExceeded, Limits, WorkerError
from dio_bench.oracle.rulepack import RulePack


class ReferenceEngine:
    """Answers each query by running ProbLog on rules + facts + ``query(label)`` directives."""

    name = "reference"

    def __init__(self, pack: RulePack, limits: Limits | None = None):
        self.pack = pack
        self.limits = limits or Limits.resolve()
        self._queries = "".join(f"query({label}).\n" for label in pack.labels)
        self._labels = list(pack.labels)
        self.queries = 0

    def query(self, facts: Sequence[str]) -> np.ndarray:
        """Probabilities of the pack's labels, in declaration order."""
        text = self.pack.program_text + "\n" + "\n".join(facts) + "\n" + self._queries
        request = {"op": "query", "program": text, "labels": self._labels,
                   "trusted": self.pack.trusted}
        try:
            reply, _ = bounded.run(request, self.limits)
        except LimitExceeded as err:
            raise RulePackError(f"query failed: {err}", self.pack.source) from None
        except WorkerError as err:
            raise RulePackError(f"query failed: {err}", *self.pack.where(err.line)) from None
        self.queries += 1
        return np.array(reply["values"], dtype=np.float64)

    def query_batch(self, batch: Sequence[Sequence[str]]) -> np.ndarray:
        return np.array([self.query(facts) for facts in batch]).reshape(len(batch), len(self.pack.labels))

    def stats(self) -> dict[str, float]:
        return {"queries": self.queries}
