"""Fuzzing the readers of records that come from users: an export whose rows were mutated
(any cell, any column, hostile text or numbers) is read as rows that pass every check, or
refused with one DioError line naming file and row; never another exception. The same for a
store whose JSON records were mutated.

``DIO_HYPOTHESIS_EXAMPLES`` raises the number of examples (as in tests/test_fuzz.py).
"""

from __future__ import annotations

import json
import os
import sqlite3
from pathlib import Path

import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dio_bench import export
from dio_bench.errors import DioError
from dio_bench.store import Store

EXAMPLES = int(os.environ.get("DIO_HYPOTHESIS_EXAMPLES", "60"))
ROOT = Path(__file__).resolve().parent.parent
#: a few committed rows of each family: what people hand over
ROWS = export.read(ROOT / "leaderboards" / "trials.csv").groupby("family").head(2)
TEXT = ROWS.pipe(export.to_text)
HOSTILE = st.one_of(
    st.text(max_size=40), st.sampled_from(["", "nan", "inf", "-inf", "1e309", "-1", "0.5", "2",
                                           "=cmd|' /C calc'!A0", "../../x", "/abs", "a\x00b",
                                           "[1, 2]", "{\"a\": 1}", "9" * 30, "True", "-0"]),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr))


def _mutated(data) -> str:
    df = pd.read_csv(pd.io.common.StringIO(TEXT), dtype=str, keep_default_na=False)
    for _ in range(data.draw(st.integers(1, 3))):
        col = data.draw(st.sampled_from(list(df.columns)))
        row = data.draw(st.integers(0, len(df) - 1))
        df.loc[row, col] = data.draw(HOSTILE)
    return df.to_csv(index=False, lineterminator="\n")


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_a_mutated_export_is_read_or_refused_in_one_line(data):
    text = _mutated(data)
    try:
        df = export.parse(text, "handed.csv")
    except DioError as err:
        message = str(err)
        assert "\n" not in message and message.startswith("handed.csv")
        return
    # what is read passes the checks the report relies on
    assert df["trial_id"].is_unique
    for col in ("seed", "frames"):
        assert (pd.to_numeric(df[col]) >= 0).all()
    assert not df["budget"].astype(str).str.contains("/").any()
    assert not df["name"].astype(str).str.contains("/").any()


@pytest.fixture(scope="module")
def good_store(tmp_path_factory):
    """A store holding one real committed row's record (through the store's own writer)."""
    path = tmp_path_factory.mktemp("records") / "r.sqlite"
    r = ROWS.iloc[0]
    spec = {"scenario": r["scenario"], "family": r["family"], "params": {"size": 8,
            "density": 0.1}, "env_version": 1, "method": r["method"], "method_version": 1,
            "reads": "", "algo": r["algo"], "hyperparams": json.loads(r["hyperparams"]),
            "alpha": float(r["alpha"]), "scale": 64.0, "seed": int(r["seed"]),
            "budget": r["budget"], "frames": int(r["frames"]),
            "deploy_episodes": int(r["deploy_episodes"]), "rules": None, "rules_sha": "",
            "versions": json.loads(r["versions"]), "tau": None}
    summary = {c: (None if pd.isna(r[c]) else r[c].item() if hasattr(r[c], "item") else r[c])
               for c in export.TRAINING + export.DEPLOYMENT if c in r.index}
    store = Store(path)
    store.write({"trial_id": "0123456789abcdef0123", "scenario": r["scenario"],
                 "family": r["family"], "params": spec["params"], "density": 0.1,
                 "method": r["method"], "algo": r["algo"], "alpha": spec["alpha"],
                 "beta": float(r["beta"]), "seed": spec["seed"], "budget": r["budget"],
                 "frames": spec["frames"], "rules": "", "rules_sha": "", "spec": spec,
                 "status": "done", "error": None, "summary": summary, "curves": [],
                 "version": "0.1.0", "git_commit": None, "started": "t0", "finished": "t1",
                 "wall_s": 1.0})
    store.close()
    return path


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.data())
def test_a_mutated_store_record_is_read_or_refused_in_one_line(tmp_path, good_store, data):
    path = tmp_path / f"m{data.draw(st.integers(0, 10**9))}.sqlite"
    path.write_bytes(good_store.read_bytes())
    db = sqlite3.connect(path)
    col = data.draw(st.sampled_from(["spec", "summary", "params", "budget", "scenario",
                                     "trial_id", "alpha", "seed"]))
    (value,) = db.execute(f"SELECT {col} FROM trials").fetchone()
    if col in ("spec", "summary", "params") and data.draw(st.booleans()):
        record = json.loads(value)
        key = data.draw(st.sampled_from(sorted(record) or ["x"]))
        record[key] = data.draw(st.one_of(HOSTILE, st.lists(st.integers(), max_size=3),
                                          st.none()))
        value = json.dumps(record)
    else:
        value = data.draw(HOSTILE)
    db.execute(f"UPDATE trials SET {col}=?", (value,))
    db.commit()
    db.close()
    try:
        rows = export.frame(export.stored_rows(Store(path, create=False)))
    except DioError as err:
        assert "\n" not in str(err)
        return
    assert len(rows) == 1
