"""dio-bench: a benchmark suite for Domain Informed Oracles (DIO).

Domain knowledge written as a ProbLog rule pack answers P(label | s_t, a_t); the translation
unit turns it into a shaped reward R = r_rl + alpha * (sum_L P(L) I(L)) / S for any RL algorithm.
"""

from __future__ import annotations

import importlib.abc as _abc
import importlib.util as _util
import os as _os
import sys as _sys

__version__ = "0.1.0"

#: subpackages that live outside this directory in a source checkout: ``envs/`` and ``rules/``
#: at the repository root (an installed copy has them inside, by pyproject's package-dir)
_MAPPED = ("envs", "rules")


class _CheckoutFinder(_abc.MetaPathFinder):
    """In a source checkout, maps exactly ``dio_bench.envs`` and ``dio_bench.rules`` to the
    repository's ``envs/`` and ``rules/``, so that code run from a checkout — ``python -m
    dio_bench.cli`` there, or Ray workers started in it — imports what an installed copy does,
    and nothing else of the repository (tests, docs) becomes part of the package."""

    def __init__(self, root: str):
        self.root = root

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.partition(".")
        if package != __name__ or name not in _MAPPED:
            return None
        directory = _os.path.join(self.root, name)
        return _util.spec_from_file_location(fullname, _os.path.join(directory, "__init__.py"),
                                             submodule_search_locations=[directory])


def _install_checkout_finder() -> None:
    here = _os.path.dirname(_os.path.abspath(__file__))
    root = _os.path.dirname(here)
    if (all(not _os.path.isdir(_os.path.join(here, name)) for name in _MAPPED)
            and all(_os.path.isfile(_os.path.join(root, name, "__init__.py")) for name in _MAPPED)
            and _os.path.isfile(_os.path.join(root, "pyproject.toml"))
            and not any(isinstance(f, _CheckoutFinder) for f in _sys.meta_path)):
        _sys.meta_path.append(_CheckoutFinder(root))


_install_checkout_finder()

from dio_bench.errors import DioError, RulePackError, ScenarioError, StoreError  # noqa: E402
from dio_bench.oracle import Oracle  # noqa: E402
from dio_bench.analysis import results  # noqa: E402

__all__ = ["Oracle", "DioError", "RulePackError", "ScenarioError", "StoreError", "results",
           "__version__"]
