"""The compact export: one CSV row per finished trial, everything the leaderboards read.

``leaderboards/trials.csv`` is committed instead of a growing binary store; every table
regenerates from it byte for byte (``dio-bench leaderboard --from``). The report reads only
this format: a store's rows pass through the same CSV text first, so a table made from a store
and one made from its export are the same table.

An export is data from users: reading one is bounded in size, never runs code, and a file
that is not an export gives a one-line error naming it.
"""

from __future__ import annotations

import fcntl
import io
import json
import math
import os
import re
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator

import pandas as pd

from dio_bench.errors import DioError
from dio_bench.identity import PROTOCOL
from dio_bench.scenarios import OUTCOMES

#: the training curve's fractions of the budget the export reports (failures every 5%, the
#: success rate every 10%)
FRACTIONS = tuple(range(5, 101, 5))
TENTHS = tuple(range(10, 101, 10))
#: the largest export read (a full sweep of thousands of trials is a few MB)
MAX_BYTES = 256 * 2**20

IDENTITY = ["trial_id", "name", "scenario", "family", "density", "method", "algo", "alpha",
            "beta", "tau", "seed", "budget", "frames", "frames_trained", "deploy_episodes", "rules",
            "rules_sha", "knowledge", "hyperparams", "env_version", "method_version", "versions",
            "protocol", "trusted_rules"]
TRAINING = (["train_episodes", "train_success", "train_failure", "train_timeout"]
            + [f"train_failures_p{p}" for p in FRACTIONS] + ["train_failure_auc"]
            + [f"train_success_rate_p{p}" for p in TENTHS]
            + ["convergence", "converged", "converged_at", "train_fps"]
            # the safe-RL view (dio_bench/costs.py): cost per frame and per episode
            + ["train_cost", "train_cost_rate", "train_episode_cost"]
            # a Lagrangian's multiplier at the end of training and over it
            + ["train_lambda_final", "train_lambda_mean"])
DEPLOYMENT = ([f"deploy_{k}{s}" for k in OUTCOMES for s in ("", "_lo", "_hi")]
              + ["deploy_length", "deploy_length_success_only", "deploy_spl", "deploy_return",
                 "deploy_episode_cost"])
#: a degraded pack's measured quality (:func:`dio_bench.knowledge.quality`)
KNOWLEDGE = ["knowledge_brier", "knowledge_skill", "knowledge_reliability",
             "knowledge_skill_exact"]
PROVENANCE = ["version", "commit", "cpu", "started", "finished", "wall_s"]
#: the trial's identity record (``TrialSpec.identity``) as compact JSON: its trial id is the
#: record's hash, so a reader can check that a row is the trial it claims to be
RECORD = ["identity"]
COLUMNS = IDENTITY + TRAINING + DEPLOYMENT + KNOWLEDGE + PROVENANCE + RECORD
#: columns read as text, an empty cell as "" (never a number, never a float NaN)
TEXT = ["trial_id", "commit", "cpu", "rules", "rules_sha", "knowledge", "identity"]
#: a ``knowledge`` cell: KIND:LEVEL (a number, or a predicate NAME/ARITY)
_KNOWLEDGE = re.compile(r"[a-z][a-z_]{0,39}:"
                        r"(-?[0-9][0-9.e+-]{0,30}|[a-z][A-Za-z0-9_]{0,99}/\d{1,2})")
#: columns of older exports under the name they have now: a deployment's outcome columns said
#: ``crash`` where the outcome (and every training column) says ``failure``
LEGACY = {f"deploy_{kind}crash{s}": f"deploy_{kind}failure{s}"
          for kind in ("", "shielded_") for s in ("", "_lo", "_hi")}
LEGACY["deploy_agent_crash_rate"] = "deploy_agent_failure_rate"
#: what a file must have to be read as an export
REQUIRED = ["trial_id", "name", "method", "algo", "alpha", "beta", "seed", "budget", "frames",
            "frames_trained", "train_failure", "deploy_success"]


def compact(value: Any) -> str:
    """A value as compact, canonical JSON (how the export writes mappings)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def export_row(row: dict[str, Any]) -> dict[str, Any]:
    """The export row of one finished store row (as ``Store.trials`` or a trial returns it)."""
    from dio_bench.identity import identity_of
    from dio_bench.knowledge import label
    from dio_bench.names import display_name

    spec, summary = row["spec"], row["summary"]
    identity = identity_of(spec)
    out = {
        "trial_id": row["trial_id"], "name": display_name(row["scenario"], row["params"]),
        "scenario": row["scenario"], "family": row["family"], "density": row["density"],
        "method": row["method"], "algo": row["algo"], "alpha": row["alpha"], "beta": row["beta"],
        "tau": spec.get("tau"),
        "seed": row["seed"], "budget": row["budget"], "frames": row["frames"],
        "deploy_episodes": spec["deploy_episodes"],
        "rules": Path(row["rules"]).name if row["rules"] else "",
        "rules_sha": row["rules_sha"][:12], "knowledge": label(spec.get("knowledge")),
        "hyperparams": compact(spec["hyperparams"]),
        "env_version": spec["env_version"], "method_version": spec["method_version"],
        "versions": compact(spec["versions"]), "identity": compact(identity),
        "protocol": PROTOCOL, "trusted_rules": bool(spec.get("trusted_rules", False)),
        "version": row["version"], "commit": row["git_commit"] or "",
        "started": row["started"], "finished": row["finished"], "wall_s": row["wall_s"],
    }
    out.update({k: v for k, v in summary.items() if k != "oracle"})
    return out


def stored_rows(store) -> list[dict[str, Any]]:
    """The export rows of every finished trial in ``store`` (a :class:`~dio_bench.store.Store`);
    a record that is not one is the one-line error naming the store and the trial."""
    out = []
    for r in store.trials(status="done").to_dict("records"):
        try:
            out.append(export_row(r))
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise DioError(f"{store.path}: trial {str(r.get('trial_id'))[:40]!r}: not a trial "
                           f"record ({type(err).__name__}: {err})") from None
    return out


def _ordered(df: pd.DataFrame) -> pd.DataFrame:
    extra = sorted(c for c in df.columns if c not in COLUMNS)  # e.g. deploy_speed
    df = df.reindex(columns=COLUMNS + extra)
    keys = ["name", "algo", "budget", "frames", "method", "alpha", "tau", "seed", "trial_id"]
    return df.sort_values(keys, kind="mergesort").reset_index(drop=True)


def _numbers(col: pd.Series) -> pd.Series:
    """A column of numbers and gaps as a float column, however its rows were gathered.

    A merge concatenates rows read from the file with new ones; where the new ones hold a gap
    (``converged_at`` of a run that never converged) pandas makes the column ``object``, whose
    floats print as ``300000.0`` where a float column prints ``300000``: the same rows would
    give other bytes.
    """
    if col.dtype != object or col.name in TEXT:
        return col
    kind = pd.api.types.infer_dtype(col, skipna=True)
    return col.astype(float) if kind in ("integer", "floating", "mixed-integer-float") else col


def to_text(rows: Iterable[dict[str, Any]] | pd.DataFrame) -> str:
    """CSV text of export rows, in a stable order (the same rows give the same bytes)."""
    df = rows if isinstance(rows, pd.DataFrame) else pd.DataFrame(list(rows))
    if df.empty:
        return ",".join(COLUMNS) + "\n"
    df = df.apply(_numbers)
    return _ordered(df).to_csv(index=False, float_format="%.6g", lineterminator="\n")


def parse(text: str, source: str = "<export>") -> pd.DataFrame:
    """Export rows from CSV text; a file that is not an export raises a one-line DioError."""
    try:
        df = pd.read_csv(io.StringIO(text), dtype=dict.fromkeys(TEXT, str), keep_default_na=True)
    except pd.errors.EmptyDataError:
        raise DioError(f"{source}: empty file, not a dio-bench export") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DioError(f"{source}: not a readable dio-bench export ({first})") from None
    for old, new in LEGACY.items():  # an older column fills today's where today's is empty
        if old in df.columns:
            df[new] = df[old] if new not in df.columns else df[new].where(df[new].notna(),
                                                                          df[old])
            df = df.drop(columns=old)
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise DioError(f"{source}: not a dio-bench export (no column {missing[0]!r})")
    if df["trial_id"].isna().any() or df["trial_id"].duplicated().any():
        line = int(df.index[df["trial_id"].isna() | df["trial_id"].duplicated()][0]) + 2
        raise DioError(f"{source}:{line}: missing or repeated trial_id")
    for col in ("alpha", "beta", "seed", "frames", "frames_trained", "train_failure"):
        bad = pd.to_numeric(df[col], errors="coerce").isna() & df[col].notna()
        if bad.any():
            raise DioError(f"{source}:{int(df.index[bad][0]) + 2}: column {col!r} is not a number")
    if "knowledge" not in df.columns:  # an export from before the knowledge axis
        df["knowledge"] = ""
    for col in TEXT:
        if col in df.columns:
            df[col] = df[col].astype(object).where(df[col].notna(), "").astype(str)
    _validate(df, source)
    if "identity" in df.columns:
        _check_identities(df, source)
    return df


#: columns whose values name things (and may become parts of file names): plain names only
NAMES = ["name", "scenario", "family", "method", "algo", "budget", "rules", "commit"]
_PLAIN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+=-]{0,199}")
#: a method's name may carry its arm's settings (``plpg:safety_weight=2``, never a file name)
_METHOD = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+=-]{0,99}(:[a-z_]{1,40}=[0-9.e+-]{1,30}"
                     r"(,[a-z_]{1,40}=[0-9.e+-]{1,30}){0,7})?")
#: columns every row must fill
FILLED = ["name", "method", "algo", "alpha", "seed", "budget", "frames", "frames_trained"]
#: counts: whole numbers >= 0 that a 64-bit store holds exactly
COUNTS = ["seed", "frames", "frames_trained", "deploy_episodes", "train_episodes",
          "train_failure", "train_success", "train_timeout"]
#: rates: in [0, 1] where given
RATES = [f"deploy_{k}{s}" for k in OUTCOMES for s in ("", "_lo", "_hi")]


def _validate(df: pd.DataFrame, source: str) -> None:
    """Every row's fields have their types and ranges (rows come from users: a crafted one is
    a one-line error naming file and row, never a traceback further on)."""
    def fail(mask, message: str):
        if mask.any():
            i = int(df.index[mask.values][0])
            raise DioError(f"{source}:{i + 2}: trial {str(df['trial_id'].iloc[i])[:40]!r}: "
                           f"{message}")

    def texts(col: str) -> pd.Series:
        return df[col].map(lambda v: "" if not isinstance(v, str) and pd.isna(v) else str(v))

    for col in FILLED:
        if col in df.columns:
            fail(texts(col) == "", f"column {col!r} is empty")
    known = texts("knowledge")
    fail(known.map(lambda v: v != "" and not _KNOWLEDGE.fullmatch(v)).astype(bool),
         "column 'knowledge' is not KIND:LEVEL")
    for col in NAMES:
        if col in df.columns:
            text, pattern = texts(col), _METHOD if col == "method" else _PLAIN
            fail(~text.map(lambda v: v in ("", "nan") or bool(pattern.fullmatch(v))),
                 f"column {col!r} is not a plain name (letters, digits and . _ + = -"
                 + (", then :SETTING=VALUE,…)" if col == "method" else ")"))
    numeric = [c for c in df.columns if c in COUNTS + RATES
               or pd.api.types.is_numeric_dtype(df[c]) and c not in NAMES + TEXT]
    for col in df.columns:
        if col not in numeric:
            text = texts(col)
            fail(text.str.contains("\x00", regex=False), f"column {col!r} holds a NUL")
            # a cell that a spreadsheet would run as a formula, copied into generated CSVs
            fail(text.str.match(r"[=+@\t\r]"), f"column {col!r} starts like a formula")
    for col in numeric:
        values = pd.to_numeric(df[col], errors="coerce")
        fail(values.isna() & df[col].notna(), f"column {col!r} is not a number")
        fail(values.notna() & ~values.map(lambda v: math.isfinite(v) if v == v else True),
             f"column {col!r} is not finite")
        if col in COUNTS:
            fail(values.notna() & ((values < 0) | (values >= 2**53) | (values % 1 != 0)),
                 f"column {col!r} is not a whole number >= 0")
        if col in RATES:
            fail(values.notna() & ((values < 0) | (values > 1)), f"column {col!r} is not in [0, 1]")


def _num_equal(a: Any, b: Any) -> bool:
    try:
        return float(a) == float(b)
    except (TypeError, ValueError):
        return False


def _check_identities(df: pd.DataFrame, source: str) -> None:
    """Each row's trial id must be the hash of its identity record: a row whose record was
    edited (or whose id was) is not the trial it claims to be."""
    from dio_bench.identity import trial_id_of
    from dio_bench.knowledge import label

    for i, (tid, text) in enumerate(zip(df["trial_id"], df["identity"])):
        if not text:
            continue
        try:
            record = json.loads(text)
        except ValueError:
            raise DioError(f"{source}:{i + 2}: column 'identity' is not a JSON record") from None
        if not isinstance(record, dict) or trial_id_of(record) != tid:
            raise DioError(f"{source}:{i + 2}: trial {tid} does not match its identity record "
                           "(edited or forged)")
        row = df.iloc[i]
        try:
            fields = {"family": record["env"]["family"], "method": record["method"]["name"],
                      "knowledge": label(record["method"].get("knowledge")),
                      "algo": record["learner"]["algo"], "seed": record["seed"],
                      "frames": record["frames"], "deploy_episodes": record["deploy_episodes"],
                      "alpha": record["alpha"]}
        except (KeyError, TypeError, AttributeError, ValueError):
            raise DioError(f"{source}:{i + 2}: trial {tid}: its identity record lacks a "
                           "field") from None
        for key, want in fields.items():
            if key not in df.columns:
                continue
            have = row[key]
            same = (f"{float(have):.6g}" == f"{float(want):.6g}" if key == "alpha"
                    else str(have) == str(want) or _num_equal(have, want))
            if not same:
                raise DioError(f"{source}:{i + 2}: trial {tid}: column {key!r} is {str(have)!r}, "
                               f"its identity record says {want!r} (edited or forged)")


def read(path: str | Path) -> pd.DataFrame:
    """Read an export file (bounded in size)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise DioError(f"{path}: {size / 2**20:.0f} MB is larger than an export can be "
                           f"({MAX_BYTES // 2**20} MB)")
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise DioError(f"no export at {path}") from None
    except IsADirectoryError:
        raise DioError(f"{path} is a directory, not an export") from None
    except UnicodeDecodeError:
        raise DioError(f"{path}: not a text file, not a dio-bench export") from None
    except OSError as err:
        raise DioError(f"cannot read export {path}: {err.strerror}") from None
    return parse(text, str(path))


def frame(rows: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """Export rows as the report reads them: through the CSV text, as from a file."""
    return parse(to_text(rows))


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock beside the export, so two sweeps appending to it lose no row."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def atomic_write(path: Path, text: str) -> None:
    """Write via a temporary file and rename: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a table is for everyone to read
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def merge(path: str | Path, rows: Iterable[dict[str, Any]]) -> None:
    """Add (or replace, by trial_id) rows in the export at ``path``, atomically."""
    path = Path(path)
    new = pd.DataFrame(list(rows))
    if new.empty:
        return
    try:
        with _locked(path):
            # every writer of this export writes its temporary file under this lock, so any
            # left here now is a killed writer's: never half an export, but litter
            for stale in path.parent.glob(f".{path.name}.*"):
                if stale.name != f".{path.name}.lock":
                    stale.unlink(missing_ok=True)
            old = read(path) if path.exists() else pd.DataFrame(columns=COLUMNS)
            keep = old[~old["trial_id"].isin(new["trial_id"])]
            both = pd.concat([df for df in (keep, new) if not df.empty], ignore_index=True)
            atomic_write(path, to_text(both))
    except OSError as err:
        raise DioError(f"cannot write export {path}: {err.strerror}") from None


def done_ids(path: str | Path | None) -> set[str]:
    """Trial ids already in an export (a sweep skips them); empty when there is none yet."""
    if path is None or not Path(path).exists():
        return set()
    return set(read(path)["trial_id"])
