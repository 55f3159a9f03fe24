"""Workers die with their driver: after ``kill -9`` of a ``dio-bench run``, every process it
started (pool workers, the multiprocessing resource tracker, the oracle's ProbLog workers, a
local Ray cluster) is gone within seconds. Processes are read from /proc (Linux)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")

#: seconds the descendants of a killed driver may take to go
GRACE_S = 15.0


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time) of a process, None if there is none."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1]), int(fields[19])


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def descendants(root: int) -> dict[int, int]:
    """pid -> start time of every living descendant of ``root``."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and st[0] != "Z":
                children.setdefault(st[1], []).append(int(entry))
    out, stack = {}, [root]
    while stack:
        for child in children.get(stack.pop(), []):
            st = _stat(child)
            if st is not None:
                out[child] = st[2]
                stack.append(child)
    return out


def survivors(snapshot: dict[int, int]) -> list[int]:
    """The processes of ``snapshot`` that still run (the same process: same start time)."""
    alive = []
    for pid, start in snapshot.items():
        st = _stat(pid)
        if st is not None and st[2] == start and st[0] != "Z":
            alive.append(pid)
    return alive


def _driver(tmp_path: Path, *extra: str) -> subprocess.Popen:
    exe = shutil.which("dio-bench", path=os.path.dirname(sys.executable)) or shutil.which("dio-bench")
    cmd = [exe] if exe else [sys.executable, "-m", "dio_bench.cli"]
    cmd += ["run", "gridworld-intermediate", "--budget", "smoke", "--frames", "400000",
            "--seeds", "4", "--workers", "2", "--results", str(tmp_path / "results.sqlite"),
            "--no-progress", *extra]
    log = open(tmp_path / "driver.log", "wb")
    return subprocess.Popen(cmd, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)


def _kill_driver_once_busy(tmp_path: Path, driver: subprocess.Popen, busy, timeout_s: float = 240.0):
    """Wait until ``busy(descendants)``, then SIGKILL the driver; the snapshot taken just before."""
    deadline = time.monotonic() + timeout_s
    snapshot: dict[int, int] = {}
    while time.monotonic() < deadline:
        assert driver.poll() is None, (tmp_path / "driver.log").read_text()[-3000:]
        snapshot = descendants(driver.pid)
        if busy(snapshot):
            break
        time.sleep(0.5)
    else:
        driver.kill()
        pytest.fail(f"the sweep never got busy: {(tmp_path / 'driver.log').read_text()[-3000:]} "
                    f"{[_cmdline(p)[:100] for p in snapshot]}")
    time.sleep(2.0)  # let the workers settle into training
    snapshot.update(descendants(driver.pid))
    names = {pid: _cmdline(pid) for pid in snapshot}
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    return snapshot, names


def _assert_all_gone(snapshot: dict[int, int], names: dict[int, str]) -> None:
    deadline = time.monotonic() + GRACE_S
    alive = survivors(snapshot)
    while alive and time.monotonic() < deadline:
        time.sleep(0.25)
        alive = survivors(snapshot)
    try:
        assert not alive, f"alive {GRACE_S:g} s after the driver's SIGKILL: " + "; ".join(
            f"{pid} {names[pid][:120]}" for pid in alive)
    finally:
        for pid in alive:  # clean up what this test started
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


_FIRST_SEEN: dict[int, float] = {}


def _pool_busy(snapshot: dict[int, int]) -> bool:
    """Two pool workers, and a trial running in one (its oracle's ProbLog worker exists), or
    workers that have been up for 30 s (a slow machine)."""
    workers = {p for p in snapshot if "spawn_main" in _cmdline(p)}
    in_trial = [p for p in snapshot if "dio_bench.oracle.worker" in _cmdline(p)
                and (_stat(p) or ("", 0, 0))[1] in workers]
    now = time.monotonic()
    up = [now - _FIRST_SEEN.setdefault(p, now) for p in workers]
    return len(workers) >= 2 and (bool(in_trial) or min(up) > 30)


def test_pool_workers_die_with_a_killed_driver(tmp_path):
    driver = _driver(tmp_path)
    snapshot, names = _kill_driver_once_busy(tmp_path, driver, _pool_busy)
    kinds = " ".join(names.values())
    assert "spawn_main" in kinds and "resource_tracker" in kinds  # what we expect to see die
    _assert_all_gone(snapshot, names)


@pytest.mark.slow
def test_a_local_ray_cluster_dies_with_a_killed_driver(tmp_path):
    pytest.importorskip("ray")
    driver = _driver(tmp_path, "--executor", "ray")

    def busy(snapshot):  # a trial runs in a Ray worker (its oracle's ProbLog worker exists)
        workers = {p for p in snapshot if _cmdline(p).startswith("ray::execute")}
        return any("dio_bench.oracle.worker" in _cmdline(p)
                   and (_stat(p) or ("", 0, 0))[1] in workers for p in snapshot)

    snapshot, names = _kill_driver_once_busy(tmp_path, driver, busy)
    _assert_all_gone(snapshot, names)


def test_a_trial_another_sweep_holds_is_left_to_it(tmp_path):
    """Two runs of one plan into one store: the second trains none of the trials the first
    holds (it would have trained each of them a second time). Locks are per process: the
    other run is a child process here."""
    import subprocess
    import sys

    from dio_bench.experiments import plan
    from dio_bench.harness.executors import Sweep, lock_file, lock_offset
    from dio_bench.store import Store

    store = Store(tmp_path / "r.sqlite")
    specs = plan("gridworld-intermediate", alphas=[0, 1], seeds=1, budget="smoke")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, sys, time; f = open(sys.argv[1], 'a'); "
         "fcntl.lockf(f, fcntl.LOCK_EX, 1, int(sys.argv[2])); print('held', flush=True); "
         "time.sleep(60)", str(lock_file(store)), str(lock_offset(specs[0].trial_id))],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        sweep = Sweep(store, specs)
        sweep._claim()
        assert [s.trial_id for s in sweep.pending] == [specs[1].trial_id]
        assert sweep.elsewhere == 1 and sweep.skipped == 1
    finally:
        holder.kill()
        holder.wait()
