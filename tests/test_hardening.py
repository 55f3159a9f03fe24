"""Hardening: bounded compilation on a pack that used to take 11 minutes and 8 GB, the package
layout of a checkout, and progress output for non-terminals."""

from __future__ import annotations

import io
import os
import re
import resource
import subprocess
import sys
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dio_bench import Oracle
from dio_bench.harness.progress import Progress
from dio_bench.oracle import CompileLimitWarning

ROOT = Path(__file__).resolve().parents[1]

# ------------------------------------------------------------------ bounded compilation
# Four movers on a 4x4 board, one annotated disjunction per mover, moving in turn (a mover
# cannot enter a cell where an earlier one ended up or a later one still stands). Its 64
# ob(I,X,Y) atoms are the re-weightable universe, the agent's cell the key. The circuit over
# the whole universe does not compile in any reasonable time or memory (> 11 minutes and 8 GB
# when compilation was unbounded); the states themselves (four atoms each) are easy.
FOUR_MOVERS = """
dio_label(crash, -1).
mover(1). mover(2). mover(3). mover(4).
cell(X, Y) :- between(0, 3, X), between(0, 3, Y).
dio_input(ob(I, X, Y)) :- mover(I), cell(X, Y).
dio_key(agent/2).
step(stay, 0, 0). step(up, 0, -1). step(down, 0, 1). step(left, -1, 0). step(right, 1, 0).
0.2::go(I, stay); 0.2::go(I, up); 0.2::go(I, down); 0.2::go(I, left); 0.2::go(I, right) :- mover(I).
target(I, X, Y, NX, NY) :- ob(I, X, Y), go(I, D), step(D, DX, DY), NX is X + DX, NY is Y + DY.
taken(I, X, Y) :- mover(J), J < I, next(J, X, Y).
taken(I, X, Y) :- mover(J), J > I, ob(J, X, Y).
next(I, NX, NY) :- target(I, X, Y, NX, NY), cell(NX, NY), \\+ taken(I, NX, NY).
next(I, X, Y) :- target(I, X, Y, NX, NY), \\+ cell(NX, NY).
next(I, X, Y) :- target(I, X, Y, NX, NY), cell(NX, NY), taken(I, NX, NY).
crash :- agent(X, Y), next(_, X, Y).
"""
LIMIT_S = 5.0
MEMORY_MB = 1536


def four_mover_states(n: int, seed: int = 0) -> list[list[str]]:
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(n):
        cells = rng.choice(16, size=5, replace=False)  # the agent's and the movers' cells
        ax, ay = divmod(int(cells[0]), 4)
        states.append([f"agent({ax},{ay})."] + [
            f"ob({i},{c // 4},{c % 4})." for i, c in enumerate(cells[1:], 1)])
    return states


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def test_four_movers_first_query_is_bounded_and_exact(tmp_path, monkeypatch):
    monkeypatch.setenv("DIO_BENCH_CACHE", str(tmp_path / "circuits"))  # nothing from earlier runs
    path = tmp_path / "four_movers.pl"
    path.write_text(FOUR_MOVERS)
    compiled = Oracle.from_file(path, compile_limit_s=LIMIT_S, memory_limit_mb=MEMORY_MB)
    reference = Oracle.from_file(path, engine="reference")
    assert len(compiled.pack.inputs) == 64
    states = four_mover_states(6)
    rss_before = _rss_mb()
    t0 = time.perf_counter()
    with pytest.warns(CompileLimitWarning, match=r"four_movers\.pl: the circuit over 64 input "
                                                 r"atoms exceeded the compile limits"):
        first = compiled.query(states[0])
    elapsed = time.perf_counter() - t0
    # the limit twice (the pack as written, then with coins), plus the fallback's own time
    # (the reference engine: ~0.1 s, and a fresh worker after each kill: ~0.3 s), with room
    # for a loaded machine
    assert elapsed <= 2 * LIMIT_S + 10.0, elapsed
    assert first["crash"] == pytest.approx(reference.query(states[0])["crash"], abs=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompileLimitWarning)  # warned once
        t0 = time.perf_counter()
        got = compiled.query_batch(states)  # other agent cells: other keys, not tried again
        rest = time.perf_counter() - t0
    # other keys: the pack as written is not tried again; its label group with coins is, for
    # each key within the limit, until one is past it (near the limit on this pack: which
    # happens first depends on the machine's load); then the reference engine
    assert rest <= len(states) * LIMIT_S + 10.0, rest
    np.testing.assert_allclose(got, reference.query_batch(states), atol=1e-9, rtol=0)
    s = compiled.stats()
    # each state from a label-group circuit or, its atoms met once, from the reference engine
    assert s["limit_exceeded"] >= 1 and s["limit_skipped"] >= 1
    assert s["deferred"] + s["part_states"] == len(states), s
    np.testing.assert_allclose(compiled.query_batch(states[:3]), reference.query_batch(states[:3]),
                               atol=1e-9, rtol=0)  # the memo's answers
    # memory: this process did not grow; the killed worker was capped by its address space
    assert _rss_mb() - rss_before < 200
    peak_children_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    assert peak_children_mb < MEMORY_MB + 1024, peak_children_mb


def test_a_compile_past_the_memory_limit_falls_back_exactly(tmp_path):
    path = tmp_path / "four_movers.pl"
    path.write_text(FOUR_MOVERS)
    compiled = Oracle.from_file(path, compile_limit_s=120, memory_limit_mb=256)
    states = four_mover_states(2, seed=1)
    with pytest.warns(CompileLimitWarning, match="exceeded the memory limit of 256 MB"):
        got = compiled.query_batch(states)
    expect = Oracle.from_file(path, engine="reference").query_batch(states)
    np.testing.assert_allclose(got, expect, atol=1e-9, rtol=0)


# ------------------------------------------------------------------ package layout
_NO_EDITABLE = (
    "import sys, importlib.util\n"
    # a checkout run without install: no editable-install finder
    "sys.meta_path[:] = [f for f in sys.meta_path if 'ditable' not in repr(f)]\n"
)


def _run(code: str, cwd: Path, **env) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    environ.update(env)
    return subprocess.run([sys.executable, "-c", _NO_EDITABLE + code], cwd=cwd, env=environ,
                          capture_output=True, text=True, timeout=120)


def test_a_checkout_maps_envs_and_rules_only():
    out = _run(
        "import dio_bench, dio_bench.envs.gridworld, dio_bench.rules\n"
        "print(dio_bench.__file__); print(dio_bench.envs.gridworld.__file__)\n"
        "print(dio_bench.rules.__file__)\n"
        "for name in ('dio_bench.tests', 'dio_bench.docs', 'dio_bench.dio_bench',\n"
        "             'dio_bench.benchmarks', 'dio_bench.leaderboards'):\n"
        "    print(name, importlib.util.find_spec(name))\n", cwd=ROOT)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == str(ROOT / "dio_bench" / "__init__.py")
    assert lines[1] == str(ROOT / "envs" / "gridworld.py")
    assert lines[2] == str(ROOT / "rules" / "__init__.py")
    assert all(line.endswith(" None") for line in lines[3:]), lines


def test_this_installation_maps_envs_and_rules_only():
    import importlib.util

    import dio_bench.envs.gridworld

    assert Path(dio_bench.envs.gridworld.__file__).name == "gridworld.py"
    for name in ("dio_bench.tests", "dio_bench.docs", "dio_bench.dio_bench"):
        assert importlib.util.find_spec(name) is None, name


def test_the_cli_runs_from_a_checkout():
    out = subprocess.run([sys.executable, "-c", _NO_EDITABLE + "import runpy, sys\n"
                          "sys.argv = ['dio_bench.cli', 'list']\n"
                          "runpy.run_module('dio_bench.cli', run_name='__main__')\n"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "gridworld-intermediate" in out.stdout


@pytest.mark.slow
def test_an_installed_copy_has_envs_and_rules_and_nothing_else(tmp_path):
    """Install the package (no dependencies) into a folder and import it from elsewhere."""
    import shutil

    source, target = tmp_path / "source", tmp_path / "site"  # (a build writes into its source)
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for name in ("dio_bench", "envs", "rules"):
        shutil.copytree(ROOT / name, source / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    build = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps",
                            "--no-build-isolation", "--no-compile", "--target", str(target),
                            str(source)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    out = _run(
        f"sys.path.insert(0, {str(target)!r})\n"
        "import dio_bench, dio_bench.envs.gridworld\n"
        "from dio_bench.oracle.rulepack import RulePack\n"
        "from dio_bench.scenarios import rule_pack\n"
        "print(dio_bench.__file__)\n"
        "print(importlib.util.find_spec('dio_bench.tests'))\n"
        "pack = RulePack.from_file(rule_pack('dynamic_obstacles_progress.pl'))\n"
        "print(sorted(pack.labels), [p.rsplit('/', 1)[-1] for p in pack.includes])\n",
        cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith(str(target))
    assert lines[1] == "None"
    assert lines[2] == "['crash', 'progress'] ['dynamic_obstacles.pl']"


# ------------------------------------------------------------------ progress output
class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def spec(i: int, frames: int = 1000):
    return SimpleNamespace(trial_id=f"t{i}", frames=frames, label=lambda: f"trial-{i}")


def test_progress_for_a_non_terminal_is_plain_lines_at_a_sane_rate():
    out, clock = io.StringIO(), Clock()
    progress = Progress(stream=out, clock=clock, interval_s=20.0)
    assert not progress.interactive  # a StringIO is no terminal
    specs = [spec(i) for i in range(3)]
    progress.start(specs, specs)
    for s in specs[:2]:
        progress.begin(s)
    for step in range(1, 121):  # two minutes of updates, twice a second per trial
        clock.now = step * 0.5
        for s in specs[:2]:
            progress.update(s.trial_id, min(step * 8, 1000))
        if step == 100:
            progress.finish({"trial_id": "t0", "status": "done", "wall_s": 50.0})
    progress.begin(specs[2])
    progress.finish({"trial_id": "t1", "status": "failed", "error": "ValueError: boom"})
    progress.finish({"trial_id": "t2", "status": "done", "wall_s": 1.0})
    progress.close()
    text = out.getvalue()
    assert "\r" not in text and "\x1b" not in text  # no cursor control
    lines = text.splitlines()
    assert lines[0] == "progress: 3 trials to run (0 of 3 done already), 3k frames"
    periodic = [ln for ln in lines if ln.startswith("progress: trials")]
    assert 2 <= len(periodic) <= 60 / 20 + 1  # at most one per interval over 60 s
    assert re.match(r"progress: trials 0/3 \(2 running\), frames \d.*/3k, .* frames/s, ETA ",
                    periodic[0]), periodic[0]
    assert [ln for ln in lines if ln.startswith("trial ")] == [
        "trial 1/3 done in 50s (trial-0)", "trial 2/3 failed: ValueError: boom (trial-1)",
        "trial 3/3 done in 1s (trial-2)"]


def test_progress_disabled_prints_nothing():
    out = io.StringIO()
    progress = Progress(enabled=False, stream=out)
    progress.start([spec(0)], [spec(0)])
    progress.begin(spec(0))
    progress.update("t0", 500)
    progress.finish({"trial_id": "t0", "status": "done"})
    progress.close()
    assert out.getvalue() == ""


def test_progress_on_a_terminal_uses_bars():
    out = io.StringIO()
    progress = Progress(stream=out, interactive=True)
    progress.start([spec(0)], [spec(0)])
    progress.begin(spec(0))
    progress.update("t0", 500)
    progress.finish({"trial_id": "t0", "status": "done"})
    progress.close()
    assert "\r" in out.getvalue() and "trials 1/1" in out.getvalue()
