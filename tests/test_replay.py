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
    assert "--episodes must be >= 1" in one_line_error(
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
