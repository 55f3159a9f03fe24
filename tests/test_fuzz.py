"""Fuzzing: mutated rule packs load into a working oracle or fail with a one-line
RulePackError naming the file, never another exception, never a hang; damaged results stores
give a one-line StoreError, never a traceback.

``DIO_HYPOTHESIS_EXAMPLES`` raises the number of examples (as in tests/test_oracle.py).
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import threading
import time
from importlib import resources
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dio_bench import Oracle, RulePackError, StoreError
from dio_bench.store import Store

EXAMPLES = int(os.environ.get("DIO_HYPOTHESIS_EXAMPLES", "30"))
#: the compile limit of each fuzzed load (seconds)
LIMIT_S = 5.0
#: a load (and two queries) may take: the input enumeration, then per query the universe
#: circuit, the circuit of the state's atoms and the reference engine, each within the limit
BOUND_S = 7 * LIMIT_S + 30.0

RULES = Path(str(resources.files("dio_bench.rules")))
PACKS = sorted(p.name for p in RULES.glob("*.pl"))

DIRECTIVES = [
    ":- consult('dynamic_obstacles.pl').", ":- use_module(library(lists)).",
    ":- use_module('evil.py').", ":- use_module(library(db)).", ":- ['highway_crash.pl'].",
    ":- dio_include('dynamic_obstacles.pl').", ":- dio_include('../rules/highway_crash.pl').",
    ":- dio_include(highway_crash).", ":- dio_include('/etc/passwd').",
    ":- dio_include('missing.pl').", ":- dio_include('dynamic_obstacles_progress.pl').",
    ":- write(hello).", ":- nl.", ":- initialization(main).", ":- unknown(fail).",
    ":- halt.", ":- true.", ":- fail.", ":- subquery(crash, P).", "dio_label(extra, 1).",
    "dio_label(crash, oops).", "dio_key(foo).", "dio_key(bar/x).", "dio_input(X) :- dio_input(X).",
    "dio_input(p(X)).", "dio_input(q(1)) :- fail.", "crash :- crash.", "1.5::crash.",
    "0.5::crash; 0.7::crash.", "loop(X) :- loop(s(X)).\ncrash :- loop(0).",
]
CHARS = st.sampled_from(list("().,;:-+\\*/%'\"[]|_=<>!?~ \t\n0123456789aAzZ") + ["\x00", "é"])


@st.composite
def mutations(draw):
    kind = draw(st.sampled_from(["delete", "duplicate", "swap", "flip", "directive", "text"]))
    at = draw(st.floats(0, 1, exclude_max=True))
    if kind == "swap":
        return kind, at, draw(st.floats(0, 1, exclude_max=True))
    if kind == "flip":
        return kind, at, draw(CHARS)
    if kind == "directive":
        return kind, at, draw(st.sampled_from(DIRECTIVES))
    if kind == "text":
        return kind, at, draw(st.text(CHARS, max_size=30))
    return kind, at, None


def mutate(text: str, steps) -> str:
    for kind, at, arg in steps:
        lines = text.split("\n")
        i = int(at * len(lines))
        if kind == "delete" and len(lines) > 1:
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "swap":
            j = int(arg * len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        elif kind in ("directive", "text"):
            lines.insert(i, arg)
        elif kind == "flip" and text:
            k = int(at * len(text))
            text = text[:k] + arg + text[k + 1:]
            continue
        text = "\n".join(lines)
    return text


def load_and_query(path: Path) -> str:
    """'ok' or the RulePackError's message; any other exception propagates."""
    try:
        oracle = Oracle.from_file(path, compile_limit_s=LIMIT_S, memory_limit_mb=1024)
        oracle.query([])
        oracle.query([f"{atom}." for atom in oracle.pack.inputs[:3]])
        return "ok"
    except RulePackError as err:
        message = str(err)
        assert "\n" not in message, message
        assert err.source and Path(err.source).parent == path.parent, message
        assert message.startswith(err.source), message
        return message


@pytest.fixture(scope="module")
def pack_dir(tmp_path_factory):
    """A copy of the shipped packs (the progress pack includes the crash pack beside it)."""
    folder = tmp_path_factory.mktemp("packs")
    for name in PACKS:
        shutil.copy(RULES / name, folder / name)
    return folder


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(PACKS), steps=st.lists(mutations(), min_size=1, max_size=3))
def test_mutated_rule_packs_load_or_fail_with_one_line(pack_dir, name, steps):
    text = mutate((pack_dir / name).read_text(), steps)
    path = pack_dir / f"mutated_{name}"
    path.write_text(text)
    outcome: list = []

    def run():
        try:
            outcome.append(load_and_query(path))
        except BaseException as err:  # noqa: BLE001 - reported below, with the pack
            outcome.append(err)

    t0 = time.monotonic()
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(BOUND_S)
    assert not thread.is_alive(), f"loading did not finish within {BOUND_S:g} s:\n{text}"
    assert time.monotonic() - t0 <= BOUND_S
    if isinstance(outcome[0], BaseException):
        raise AssertionError(f"{type(outcome[0]).__name__} for the mutated pack:\n{text}") \
            from outcome[0]


def test_the_shipped_packs_load():
    for name in PACKS:
        assert load_and_query(RULES / name) == "ok", name


# ------------------------------------------------------------------ damaged results stores
def _row(trial_id: str) -> dict:
    return {"trial_id": trial_id, "scenario": "s", "family": "f", "params": {"density": 0.1},
            "density": 0.1, "method": "none", "algo": "ppo", "alpha": 0.0, "beta": 0.0,
            "seed": 0, "budget": "smoke", "frames": 10, "rules": "r.pl", "rules_sha": "abc",
            "spec": {"x": "y" * 300}, "status": "done", "error": None,
            "summary": {"train_failure": 3}, "curves": [{"frames": 5}], "version": "0",
            "git_commit": None, "started": "t0", "finished": "t1", "wall_s": 1.0}


EPISODES = [{"outcome": "success", "length": 5, "return": 1.0, "metrics": {"speed": 1.0}}] * 8


@pytest.fixture(scope="module")
def good_store(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("store") / "good.sqlite"
    store = Store(path)
    for i in range(40):
        store.write(_row(f"t{i}"), EPISODES)
    store._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    store.close()
    return path.read_bytes()


def _fresh(folder: Path, data: bytes) -> Path:
    path = folder / "damaged.sqlite"
    for suffix in ("", "-wal", "-shm"):
        Path(str(path) + suffix).unlink(missing_ok=True)
    path.write_bytes(data)
    return path


def _one_line_store_error(path: Path, err: StoreError) -> None:
    assert "\n" not in str(err) and str(path) in str(err), str(err)


@settings(max_examples=3 * EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_truncated_and_foreign_bytes_give_a_store_error(tmp_path, good_store, data):
    kind = data.draw(st.sampled_from(["truncated", "random", "header"]))
    if kind == "truncated":
        raw = good_store[:data.draw(st.integers(1, len(good_store) - 1))]
    elif kind == "random":
        raw = data.draw(st.binary(min_size=1, max_size=8192))
    else:  # a damaged header: SQLite's magic string and page size
        k = data.draw(st.integers(0, 99))
        raw = good_store[:k] + bytes([good_store[k] ^ 0xFF]) + good_store[k + 1:]
    path = _fresh(tmp_path, raw)
    try:
        Store(path).close()
    except StoreError as err:
        _one_line_store_error(path, err)


def test_a_directory_or_an_unreadable_parent_is_a_store_error(tmp_path):
    with pytest.raises(StoreError, match="is a directory"):
        Store(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StoreError) as err:
        Store(blocker / "r.sqlite")
    assert "\n" not in str(err.value)


def _read_everything(path: Path) -> None:
    store = Store(path)
    try:
        store.done_ids()
        store.status("t1")
        store.trials()
        store.episodes()
    finally:
        store.close()


@settings(max_examples=3 * EXAMPLES, deadline=None, derandomize=True, report_multiple_bugs=False,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_pages_give_a_store_error(tmp_path, good_store, data):
    raw = bytearray(good_store)
    if data.draw(st.booleans()):  # one page overwritten
        page = data.draw(st.integers(1, len(raw) // 4096 - 1))
        raw[page * 4096:(page + 1) * 4096] = data.draw(st.binary(min_size=4096, max_size=4096))
    else:  # bytes changed anywhere past the header
        for _ in range(data.draw(st.integers(1, 40))):
            raw[data.draw(st.integers(100, len(raw) - 1))] = data.draw(st.integers(0, 255))
    path = _fresh(tmp_path, bytes(raw))
    try:
        _read_everything(path)
    except StoreError as err:
        _one_line_store_error(path, err)


def _undecodable_schema(path: Path) -> None:
    """A byte of the schema's SQL text that is not UTF-8: SQLite's error message quotes it."""
    store = Store(path)
    store._db.execute("PRAGMA journal_mode=DELETE")
    store.close()
    raw = bytearray(path.read_bytes())
    raw[raw.index(b"CREATE TABLE meta") + 7] = 0xEF
    path.write_bytes(bytes(raw))


def _foreign(path: Path) -> None:
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE trials (id INTEGER, name TEXT)")
    db.execute("INSERT INTO trials VALUES (1, 'not dio-bench')")
    db.commit()
    db.close()


def _bad_json(path: Path) -> None:
    store = Store(path)
    store.write(_row("t1"), EPISODES)
    store.close()
    db = sqlite3.connect(path)
    db.execute("UPDATE trials SET summary = '{broken'")
    db.execute("UPDATE episodes SET metrics = '{broken'")
    db.commit()
    db.close()


@pytest.mark.parametrize("damage", [_undecodable_schema, _foreign, _bad_json],
                         ids=["undecodable-schema", "foreign-sqlite", "bad-json"])
def test_damaged_contents_give_a_store_error(tmp_path, damage):
    """Schema text that is not UTF-8 (sqlite3 fails to decode its own error message), a foreign
    SQLite file (refused untouched), and undecodable JSON columns."""
    path = tmp_path / "r.sqlite"
    damage(path)
    try:
        _read_everything(path)
        store = Store(path)
        store.trials()
        store.close()
    except StoreError as err:
        _one_line_store_error(path, err)
        return
    pytest.fail("a damaged store opened and read without an error")
