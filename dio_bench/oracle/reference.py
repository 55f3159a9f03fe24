"""Reference engine: the program is rebuilt and solved by ProbLog (SDD) for every query.

Slow (milliseconds a query: parsing and grounding dominate) but obviously right; the compiled
engine is tested against it.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from problog import get_evaluatable
from problog.errors import ProbLogError
from problog.program import PrologString

from dio_bench.errors import RulePackError
from dio_bench.oracle.rulepack import RulePack, _problog_message, grounding_limit


class ReferenceEngine:
    """Answers each query by running ProbLog on rules + facts + ``query(label)`` directives."""

    name = "reference"

    def __init__(self, pack: RulePack):
        self.pack = pack
        self._queries = "".join(f"query({label}).\n" for label in pack.labels)
        self.queries = 0

    def query(self, facts: Sequence[str]) -> np.ndarray:
        """Probabilities of the pack's labels, in declaration order."""
        text = self.pack.program_text + "\n" + "\n".join(facts) + "\n" + self._queries
        try:
            with grounding_limit(self.pack.source):
                result = get_evaluatable("sdd").create_from(PrologString(text)).evaluate()
        except ProbLogError as err:
            raise RulePackError(f"query failed: {_problog_message(err)}", self.pack.source) from None
        self.queries += 1
        by_name = {str(term): float(p) for term, p in result.items()}
        return np.array([by_name.get(label, 0.0) for label in self.pack.labels])

    def query_batch(self, batch: Sequence[Sequence[str]]) -> np.ndarray:
        return np.array([self.query(facts) for facts in batch]).reshape(len(batch), len(self.pack.labels))

    def stats(self) -> dict[str, float]:
        return {"queries": self.queries}
