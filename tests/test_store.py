"""Results store: atomic trials, skip and resume, clear errors for bad files, concurrency."""

from __future__ import annotations

import sqlite3
import subprocess
import sys

import pytest

from dio_bench import StoreError
from dio_bench.store import Store


def row(trial_id: str, status: str = "done", **kw) -> dict:
    base = {"trial_id": trial_id, "scenario": "s", "family": "f", "params": {"density": 0.1},
            "density": 0.1, "method": "none", "algo": "ppo", "alpha": 0.0, "beta": 0.0,
            "seed": 0, "budget": "smoke", "frames": 10, "rules": "r.pl", "rules_sha": "abc", "spec": {"x": 1}, "status": status,
            "error": None, "summary": {"train_failure": 3}, "curves": [{"frames": 5}],
            "version": "0", "git_commit": None, "started": "t0", "finished": "t1", "wall_s": 1.0}
    return {**base, **kw}


EPISODES = [{"outcome": "success", "length": 5, "return": 1.0, "metrics": {}},
            {"outcome": "failure", "length": 2, "return": -1.0, "metrics": {"speed": 3.0}}]


def test_write_read_and_skip(tmp_path):
    store = Store(tmp_path / "r.sqlite")
    assert store.status("t1") is None
    store.write(row("t1"), EPISODES)
    store.write(row("t2", status="failed", error="boom"), [])
    assert store.status("t1") == "done" and store.status("t2") == "failed"
    assert store.done_ids() == {"t1"}  # a failed trial is retried by the next run
    df = store.trials()
    assert df.set_index("trial_id").loc["t1", "summary"] == {"train_failure": 3}
    eps = store.episodes(["t1"])
    assert list(eps["outcome"]) == ["success", "failure"] and eps["metrics"][1] == {"speed": 3.0}


def test_a_failing_write_leaves_no_partial_trial(tmp_path):
    store = Store(tmp_path / "r.sqlite")
    bad = EPISODES + [{"outcome": "success", "length": None, "return": 0.0}]  # NOT NULL violated
    with pytest.raises(StoreError):
        store.write(row("t1"), bad)
    assert store.status("t1") is None and store.episodes().empty


def test_rewriting_a_trial_replaces_its_episodes(tmp_path):
    store = Store(tmp_path / "r.sqlite")
    store.write(row("t1", status="failed"), [])
    store.write(row("t1"), EPISODES)
    assert len(store.episodes(["t1"])) == 2 and store.status("t1") == "done"


def test_corrupt_file_is_a_clear_error(tmp_path):
    path = tmp_path / "r.sqlite"
    path.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="cannot use results store"):
        Store(path)


def test_unknown_schema_is_a_clear_error(tmp_path):
    path = tmp_path / "r.sqlite"
    Store(path).close()
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value='99' WHERE key='schema'")
    db.commit()
    db.close()
    with pytest.raises(StoreError, match="schema 99"):
        Store(path)


def test_directory_and_unwritable_paths(tmp_path):
    with pytest.raises(StoreError, match="is a directory"):
        Store(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StoreError):
        Store(blocker / "sub" / "r.sqlite")


def test_locked_store_times_out_with_a_clear_error(tmp_path):
    path = tmp_path / "r.sqlite"
    Store(path).close()
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        with pytest.raises(StoreError):
            Store(path, timeout_s=0.2)
    finally:
        holder.execute("ROLLBACK")
        holder.close()


WRITER = """
import sys
from dio_bench.store import Store
path, prefix, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
store = Store(path)
base = {"scenario": "s", "family": "f", "params": {}, "density": 0.1, "method": "none",
        "algo": "ppo", "alpha": 0.0, "beta": 0.0, "seed": 0,
        "budget": "smoke", "frames": 10, "rules": "r.pl", "rules_sha": "abc", "spec": {},
        "status": "done", "summary": {}, "curves": []}
eps = [{"outcome": "success", "length": 5, "return": 1.0}, {"outcome": "failure", "length": 2,
        "return": -1.0}]
for i in range(n):
    store.write({**base, "trial_id": f"{prefix}{i}"}, eps)
"""


def test_two_processes_share_one_store(tmp_path):
    path = str(tmp_path / "r.sqlite")
    Store(path).close()
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, path, p, "40"]) for p in ("a", "b")]
    for p in procs:
        assert p.wait(120) == 0
    store = Store(path)
    assert len(store.done_ids()) == 80 and len(store.episodes()) == 160
    assert sqlite3.connect(path).execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_a_foreign_sqlite_file_is_refused_untouched(tmp_path):
    path = tmp_path / "theirs.sqlite"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE trials (id INTEGER, name TEXT)")
    db.commit()
    db.close()
    before = path.read_bytes()
    with pytest.raises(StoreError, match="not a dio-bench results store"):
        Store(path)
    assert path.read_bytes() == before


def test_a_model_is_kept_beside_the_store(tmp_path):
    store = Store(tmp_path / "r.sqlite")
    path = store.write_model("0123456789abcdef0123", b"zipbytes")
    assert path == tmp_path / "r.sqlite.models" / "0123456789abcdef0123.zip"
    assert path.read_bytes() == b"zipbytes"
    assert not list(path.parent.glob(".*"))  # no temporary file left behind


@pytest.mark.parametrize("bad", ["../../x", "t1", "0123456789abcdef/../../x", ""])
def test_a_trial_id_is_checked_before_it_becomes_a_path(tmp_path, bad):
    from dio_bench.errors import StoreError

    with pytest.raises(StoreError, match="is not a trial id"):
        Store(tmp_path / "r.sqlite").model_path(bad)


def test_a_store_on_read_only_media_is_read(tmp_path, monkeypatch):
    """A store handed over read-only (here: os.access says no write, as on read-only media;
    root could write anyway) is opened read-only and read as it is."""
    import os

    path = tmp_path / "r.sqlite"
    writer = Store(path)
    writer.write(row("0123456789abcdef0123"))
    writer.close()  # as a store handed over is: closed, its log folded in
    monkeypatch.setattr(os, "access", lambda p, mode: mode != os.W_OK)
    store = Store(path, create=False)
    assert store.read_only and list(store.trials()["trial_id"]) == ["0123456789abcdef0123"]
