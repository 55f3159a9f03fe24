"""Errors that reach the user as one line, never as a traceback."""

from __future__ import annotations


class DioError(Exception):
    """Base class: a problem the user can fix; the CLI prints ``str(err)`` and exits 2."""


class RulePackError(DioError):
    """A rule pack that cannot be used (syntax, labels, probabilities). Names file and line."""

    def __init__(self, message: str, source: str | None = None, line: int | None = None):
        where = source or "<rules>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")
        self.source = source
        self.line = line


class ScenarioError(DioError):
    """An unknown scenario or an invalid scenario parameter."""


class StoreError(DioError):
    """A results store that cannot be opened, is corrupt, locked, or of an unknown schema."""
