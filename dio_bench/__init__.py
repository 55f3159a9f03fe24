"""dio-bench: a benchmark suite for Domain Informed Oracles (DIO).

Domain knowledge written as a ProbLog rule pack answers P(label | s_t, a_t); the translation
unit turns it into a shaped reward R = r_rl + alpha * (sum_L P(L) I(L)) / S for any RL algorithm.
"""

from __future__ import annotations

import os as _os

__version__ = "0.1.0"

# In a source checkout envs/ and rules/ sit beside this package, and an installed copy maps them
# in (pyproject's package-dir). Map them here too, so that code run from a checkout — `python -m
# dio_bench.cli` there, or Ray workers started in it — imports what an installed copy does.
_here = _os.path.dirname(_os.path.abspath(__file__))
_root = _os.path.dirname(_here)
if (not _os.path.isdir(_os.path.join(_here, "envs"))
        and _os.path.isfile(_os.path.join(_root, "envs", "__init__.py"))
        and _os.path.isfile(_os.path.join(_root, "pyproject.toml"))):
    __path__.append(_root)  # type: ignore[name-defined]  # noqa: F821

from dio_bench.errors import DioError, RulePackError, ScenarioError, StoreError
from dio_bench.oracle import Oracle

__all__ = ["Oracle", "DioError", "RulePackError", "ScenarioError", "StoreError", "__version__"]
