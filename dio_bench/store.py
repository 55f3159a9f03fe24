"""SQLite results store: one row per trial, one per deployment episode, written atomically.

A trial's rows go in one transaction, so a killed run never leaves half a trial; WAL mode and a
busy timeout let several ``dio-bench run`` processes share one store.
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import quote
from typing import Any, Iterator

import pandas as pd

from dio_bench.errors import StoreError

SCHEMA_VERSION = 2
DEFAULT_PATH = "dio-results.sqlite"
ENV_VAR = "DIO_BENCH_RESULTS"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS trials (
    trial_id TEXT PRIMARY KEY,
    scenario TEXT NOT NULL, family TEXT NOT NULL, params TEXT NOT NULL, density REAL,
    method TEXT NOT NULL, algo TEXT NOT NULL, alpha REAL NOT NULL, beta REAL NOT NULL,
    seed INTEGER NOT NULL, budget TEXT NOT NULL, frames INTEGER NOT NULL,
    rules TEXT NOT NULL, rules_sha TEXT NOT NULL, spec TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('done', 'failed')), error TEXT,
    summary TEXT, curves TEXT, version TEXT, git_commit TEXT,
    started TEXT, finished TEXT, wall_s REAL
);
CREATE TABLE IF NOT EXISTS episodes (
    trial_id TEXT NOT NULL REFERENCES trials(trial_id) ON DELETE CASCADE,
    idx INTEGER NOT NULL, outcome TEXT NOT NULL, length INTEGER NOT NULL, ret REAL NOT NULL,
    metrics TEXT, PRIMARY KEY (trial_id, idx)
);
"""


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def default_path() -> Path:
    """``$DIO_BENCH_RESULTS`` or ``dio-results.sqlite`` in the working directory."""
    return Path(os.environ.get(ENV_VAR) or DEFAULT_PATH)



#: what a trial id looks like (the hex digest prefix of its identity record)
_TRIAL_ID = re.compile(r"[0-9a-f]{8,64}")

class Store:
    """The results of every trial run against one SQLite file."""

    def __init__(self, path: str | Path | None = None, timeout_s: float = 60.0,
                 create: bool = True):
        self.path = Path(path) if path is not None else default_path()
        if self.path.is_dir():
            raise StoreError(f"results path {self.path} is a directory")
        if not create and not self.path.exists():
            raise StoreError(f"no results store at {self.path}")
        # a store handed over on read-only media (or without write permission) is read as it
        # is: opening it the usual way would need to write its journal beside it
        self.read_only = not create and not (os.access(self.path, os.W_OK)
                                             and os.access(self.path.parent, os.W_OK))
        try:
            if self.read_only:
                # immutable: no journal to read or write beside it (where a write-ahead log is
                # there, its pages are read through it instead)
                wal = self.path.with_name(self.path.name + "-wal").exists()
                uri = (f"file:{quote(str(self.path.resolve()))}?mode=ro"
                       + ("" if wal else "&immutable=1"))
                self._db = sqlite3.connect(uri, uri=True, timeout=timeout_s,
                                           isolation_level=None)
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._db = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None)
            tables = {r[0] for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
            if tables and "meta" not in tables:  # someone else's database: leave it untouched
                self._db.close()
                raise StoreError(f"{self.path} is an SQLite file but not a dio-bench results "
                                 f"store (use another --results)")
            if self.read_only:
                row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
                if row is None or row[0] != str(SCHEMA_VERSION):
                    raise StoreError(f"results store {self.path} is not one this dio-bench "
                                     f"reads (schema {row[0] if row else 'none'})")
                return
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA foreign_keys=ON")
            with self._tx():
                for stmt in filter(str.strip, _SCHEMA.split(";")):
                    self._db.execute(stmt)
                row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
                if row is None:
                    self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
                elif row[0] != str(SCHEMA_VERSION):
                    raise StoreError(f"results store {self.path} has schema {row[0]}, this "
                                     f"dio-bench reads schema {SCHEMA_VERSION} (use another --results)")
        except (sqlite3.Error, ValueError) as err:  # ValueError: undecodable text in the file
            raise StoreError(f"cannot use results store {self.path}: {_first_line(err)}") from None
        except OSError as err:
            raise StoreError(f"cannot open results store {self.path}: {err.strerror}") from None

    @contextmanager
    def _reading(self) -> Iterator[None]:
        """Reads of a damaged store fail with one line, never a traceback."""
        try:
            yield
        except (sqlite3.Error, pd.errors.DatabaseError, ValueError, TypeError) as err:
            # ValueError covers undecodable text and JSON (JSONDecodeError)
            raise StoreError(f"cannot read results store {self.path}: {_first_line(err)}") from None

    @contextmanager
    def _tx(self) -> Iterator[None]:
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        else:
            self._db.execute("COMMIT")

    def model_path(self, trial_id: str) -> Path:
        """Where a trial's final model is kept: ``<store>.models/<trial_id>.zip`` (SB3 format).
        The id is checked as an id first: a crafted one (``../../x``) must not become a path."""
        if not isinstance(trial_id, str) or not _TRIAL_ID.fullmatch(trial_id):
            raise StoreError(f"{self.path}: {str(trial_id)[:40]!r} is not a trial id")
        return self.path.with_name(self.path.name + ".models") / f"{trial_id}.zip"

    def write_model(self, trial_id: str, data: bytes) -> Path:
        """Keep a trial's model beside the store (atomically: a reader never sees half)."""
        path = self.model_path(trial_id)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp")
            tmp.write_bytes(data)
            tmp.replace(path)
        except OSError as err:
            raise StoreError(f"cannot keep the model of trial {trial_id} in {path.parent}: "
                             f"{err.strerror}") from None
        return path

    def close(self) -> None:
        self._db.close()

    def status(self, trial_id: str) -> str | None:
        """'done', 'failed' or None (never run)."""
        with self._reading():
            row = self._db.execute("SELECT status FROM trials WHERE trial_id=?",
                                   (trial_id,)).fetchone()
        return row[0] if row else None

    def done_ids(self) -> set[str]:
        with self._reading():
            return {r[0] for r in self._db.execute(
                "SELECT trial_id FROM trials WHERE status='done'")}

    def write(self, row: dict[str, Any], episodes: list[dict[str, Any]] = ()) -> None:
        """Write (or replace) one trial and its deployment episodes in a single transaction."""
        cols = ["trial_id", "scenario", "family", "params", "density", "method", "algo", "alpha",
                "beta", "seed", "budget", "frames", "rules", "rules_sha", "spec", "status", "error", "summary", "curves",
                "version", "git_commit", "started", "finished", "wall_s"]
        values = [json.dumps(row[c]) if isinstance(row.get(c), (dict, list)) else row.get(c)
                  for c in cols]
        try:
            with self._tx():
                self._db.execute("DELETE FROM episodes WHERE trial_id=?", (row["trial_id"],))
                self._db.execute(f"INSERT OR REPLACE INTO trials ({','.join(cols)}) "
                                 f"VALUES ({','.join('?' * len(cols))})", values)
                self._db.executemany(
                    "INSERT INTO episodes VALUES (?,?,?,?,?,?)",
                    [(row["trial_id"], i, e["outcome"], e["length"], e["return"],
                      json.dumps(e.get("metrics", {}))) for i, e in enumerate(episodes)])
        except sqlite3.DatabaseError as err:
            raise StoreError(f"cannot write to results store {self.path}: {err}") from None

    def trials(self, **where: Any) -> pd.DataFrame:
        """Trials as a DataFrame (JSON columns decoded), filtered by equality on columns."""
        sql = "SELECT * FROM trials"
        if where:
            sql += " WHERE " + " AND ".join(f"{k}=?" for k in where)
        # a stable order, whatever ran first
        sql += " ORDER BY scenario, density, algo, method, alpha, seed, trial_id"
        with self._reading():
            df = pd.read_sql_query(sql, self._db, params=list(where.values()))
            for col in ("params", "spec", "summary", "curves"):
                df[col] = df[col].map(lambda s: self._json(s, col))
        return df

    def _json(self, text: Any, column: str) -> Any:
        """A JSON column of a stored row, or the one-line error naming the store and column."""
        if not text:
            return None
        try:
            value = json.loads(text)
        except (TypeError, ValueError, RecursionError):
            raise StoreError(f"{self.path}: a stored trial's {column!r} is not JSON") from None
        if column in ("params", "spec", "summary") and not isinstance(value, dict):
            raise StoreError(f"{self.path}: a stored trial's {column!r} is not a record")
        return value

    def episodes(self, trial_ids: list[str] | None = None) -> pd.DataFrame:
        sql = "SELECT * FROM episodes"
        params: list[str] = []
        if trial_ids is not None:
            sql += f" WHERE trial_id IN ({','.join('?' * len(trial_ids))})"
            params = list(trial_ids)
        with self._reading():
            df = pd.read_sql_query(sql + " ORDER BY trial_id, idx", self._db, params=params)
            df["metrics"] = df["metrics"].map(lambda s: json.loads(s) if s else {})
        return df
