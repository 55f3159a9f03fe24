"""dio-bench: a benchmark suite for Domain Informed Oracles (DIO).

Domain knowledge written as a ProbLog rule pack answers P(label | s_t, a_t); the translation
unit turns it into a shaped reward R = r_rl + alpha * (sum_L P(L) I(L)) / S for any RL algorithm.
"""

from __future__ import annotations

__version__ = "0.1.0"

from dio_bench.errors import DioError, RulePackError, ScenarioError, StoreError
from dio_bench.oracle import Oracle

__all__ = ["Oracle", "DioError", "RulePackError", "ScenarioError", "StoreError", "__version__"]
