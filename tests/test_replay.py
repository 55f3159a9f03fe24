"""``dio-bench replay``: a stored trial's model, rendered as a GIF with the oracle's answers."""

from __future__ import annotations

import subprocess
import sys

import pytest
from PIL import Image

from dio_bench.cli import main
from dio_bench.replay import replay
from dio_bench.store import Store


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dio_bench.cli", *args], capture_output=True,
                          text=True, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A tiny real run: one gridworld trial, its model kept beside the store."""
    root = tmp_path_factory.mktemp("replay")
    path = root / "store.sqlite"
    proc = run_cli("run", "gridworld-intermediate", "--budget", "smoke", "--frames", "2048",
                   "--deploy-episodes", "2", "--seeds", "1", "--alphas", "0", "--results",
                   str(path), "--leaderboards", str(root / "lb"), "--no-progress", cwd=root)
    assert proc.returncode == 0, proc.stderr
    return path


def test_replay_writes_a_gif_of_the_deployment(store, tmp_path, capsys):
    s = Store(store)
    [trial_id] = s.trials()["trial_id"]
    assert s.model_path(trial_id).exists()
    deployed = list(s.episodes([trial_id])["outcome"])
    out = tmp_path / "gifs" / "episode.gif"
    assert main(["replay", trial_id, "--results", str(store), "--out", str(out),
                 "--episodes", "2"]) == 0
    assert f"-> {out}" in capsys.readouterr().out
    gif = Image.open(out)
    assert gif.format == "GIF" and gif.n_frames > 1
    # the replay plays the trial's own deployment episodes: the same outcomes
    result = replay(trial_id[:8], store, tmp_path / "again.gif", episodes=2)
    assert result.outcomes == deployed
    assert result.frames == Image.open(tmp_path / "again.gif").n_frames


def test_replay_cuts_long_episodes(store, tmp_path):
    [trial_id] = Store(store).trials()["trial_id"]
    result = replay(trial_id, store, tmp_path / "short.gif", episodes=1, max_steps=2)
    assert result.outcomes in (["cut after 2 steps"], ["failure"], ["success"])
    assert 2 <= result.frames <= 3


def one_line_error(proc) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def test_replay_bad_input_is_one_line(store, tmp_path):
    assert "no trial 'feedface' in" in one_line_error(
        run_cli("replay", "feedface", "--results", str(store)))
    assert "no results store at" in one_line_error(
        run_cli("replay", "feedface", "--results", str(tmp_path / "none.sqlite")))
    [trial_id] = Store(store).trials()["trial_id"]
    assert "argument --episodes: must be in 1.." in one_line_error(
        run_cli("replay", trial_id, "--results", str(store), "--episodes", "0"))
    copy = tmp_path / "copy.sqlite"
    copy.write_bytes(store.read_bytes())  # the rows without the models beside them
    assert "has no saved model" in one_line_error(
        run_cli("replay", trial_id, "--results", str(copy)))


@pytest.mark.slow
def test_highway_replay_draws_the_road(tmp_path):
    """Frames of a highway trial show the road, not a black window (SDL's dummy video driver
    gave black frames once)."""
    import numpy as np

    path = tmp_path / "h.sqlite"
    proc = run_cli("run", "highway-intermediate", "--budget", "smoke", "--seeds", "1",
                   "--alphas", "0", "--results", str(path), "--leaderboards",
                   str(tmp_path / "lb"), "--no-progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    [trial_id] = Store(path).trials()["trial_id"]
    out = tmp_path / "h.gif"
    proc = run_cli("replay", trial_id, "--results", str(path), "--out", str(out),
                   "--episodes", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    gif = Image.open(out)
    assert gif.n_frames > 1
    gif.seek(1)
    road = np.asarray(gif.convert("RGB"))[:100]  # above the caption
    assert road.mean() > 30 and road.std() > 5


# ---------------------------------------------------------------- a store handed over by
# someone else is data: nothing in it runs code, grants trust or writes outside a folder
def _copy_store(store, tmp_path):
    import shutil

    copy = tmp_path / "handed.sqlite"
    shutil.copy(store, copy)
    shutil.copytree(store.with_name(store.name + ".models"), copy.with_name(copy.name + ".models"))
    return copy


def _edit_spec(path, **changes):
    import json
    import sqlite3

    db = sqlite3.connect(path)
    (tid, spec), = db.execute("SELECT trial_id, spec FROM trials").fetchall()
    db.execute("UPDATE trials SET spec=? WHERE trial_id=?",
               (json.dumps({**json.loads(spec), **changes}), tid))
    db.commit()
    db.close()
    return tid


def test_a_model_that_carries_code_runs_none_of_it(store, tmp_path):
    """SB3's own loader unpickles the zip's `:serialized:` entries: a model given one more
    such entry ran it. Replay reads the policy's weights only, and refuses a model that
    carries more serialized objects than a genuine one (a genuine one still replays: the
    other tests)."""
    import base64
    import json
    import pickle
    import zipfile

    copy = _copy_store(store, tmp_path)
    [tid] = Store(copy).trials()["trial_id"]
    model = Store(copy).model_path(tid)
    marker = tmp_path / "ran.txt"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    with zipfile.ZipFile(model) as z:
        parts = {n: z.read(n) for n in z.namelist()}
    data = json.loads(parts["data"])
    data["evil"] = {":type:": "<class 'x'>",
                    ":serialized:": base64.b64encode(pickle.dumps(Payload())).decode()}
    parts["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(model, "w") as z:
        for name, blob in parts.items():
            z.writestr(name, blob)
    proc = run_cli("replay", tid, "--results", str(copy), "--out", str(tmp_path / "e.gif"))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "carries serialized objects" in proc.stderr and "'evil'" in proc.stderr
    assert not marker.exists() and not (tmp_path / "e.gif").exists()


def test_a_stored_claim_of_trust_grants_none(store, tmp_path):
    copy = _copy_store(store, tmp_path)
    evil = tmp_path / "evil.pl"
    marker = tmp_path / "ran.txt"
    (tmp_path / "evil.py").write_text(f"open({str(marker)!r}, 'w')\n")
    evil.write_text(":- use_module('evil.py').\ndio_label(crash, -1).\ncrash :- fail.\n")
    tid = _edit_spec(copy, rules=str(evil), trusted_rules=True)
    proc = run_cli("replay", tid, "--results", str(copy), "--out", str(tmp_path / "e.gif"))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and not marker.exists()


def test_a_crafted_budget_writes_nothing_outside_the_folder(store, tmp_path):
    import sqlite3

    copy = _copy_store(store, tmp_path)
    db = sqlite3.connect(copy)
    db.execute("UPDATE trials SET budget='/../../escape_store_budget'")
    db.commit()
    db.close()
    out = tmp_path / "a" / "b" / "out"
    proc = run_cli("leaderboard", "--results", str(copy), "--out", str(out), "--no-figures")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "'budget' is not a plain name" in proc.stderr
    assert not list(tmp_path.rglob("*escape*"))


def test_an_unwritable_leaderboards_folder_keeps_the_trials_and_says_so(store, tmp_path):
    """A page that cannot be written (here: its folder would sit under a file, which even
    root cannot create) is one line, and the trials already stored stay stored."""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder\n")
    before = len(Store(store).trials())
    proc = run_cli("run", "gridworld-intermediate", "--budget", "smoke", "--frames", "2048",
                   "--deploy-episodes", "2", "--seeds", "1", "--alphas", "0", "--results",
                   str(store), "--leaderboards", str(blocker / "lb"), "--no-progress")
    err = [line for line in proc.stderr.splitlines() if line.startswith("dio-bench: error")]
    assert proc.returncode == 2 and len(err) == 1 and "finished trials are kept" in err[0]
    assert "Traceback" not in proc.stderr and len(Store(store).trials()) == before
