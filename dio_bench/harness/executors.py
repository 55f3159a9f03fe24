"""Executors: run planned trials in this process, on a local process pool, or on Ray.

Only the driver writes to the store, one transaction per finished trial, so a killed sweep
loses at most the trials that were running, and a re-run skips every trial already done.
A trial that raises is stored as failed with its error and retried by the next run.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import subprocess
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

from dio_bench import export as export_mod
from dio_bench.errors import DioError
from dio_bench.harness.spec import TrialSpec
from dio_bench.harness.trial import run_trial, trial_row
from dio_bench.store import Store

EXECUTORS = ("local", "ray")


#: what dio-bench itself writes into a checkout (a run's tables, the paper's report): editing
#: them changes no result, so they do not make the code ``-dirty``
OUTPUTS = ("leaderboards", "paper")


def code_version(where: Path | None = None) -> str | None:
    """The commit of the code that runs, ``-dirty`` when it has uncommitted changes (taken
    once by the driver, when a sweep starts: its workers run the code imported then). Changes
    under :data:`OUTPUTS` do not count: ``dio-bench run`` writes its leaderboard there, and the
    next run of the same code would otherwise read as dirty. For an installed copy (a wheel in
    site-packages is no checkout, even inside one) it is what the installer declared in
    ``$DIO_BENCH_COMMIT`` (``.ci/nightly`` sets it), else None."""
    here = where or Path(__file__).resolve().parent
    git = lambda *args: subprocess.run(["git", *args], capture_output=True, text=True,  # noqa: E731
                                       cwd=here, timeout=5)
    try:
        if git("ls-files", "--error-unmatch", "executors.py").returncode != 0:
            return os.environ.get("DIO_BENCH_COMMIT") or None
        commit = git("describe", "--always", "--abbrev=12").stdout.strip()
        if not commit:
            return None
        changed = git("status", "--porcelain", "--untracked-files=no", "--", ":(top)",
                      *[f":(top,exclude){d}" for d in OUTPUTS])
        return f"{commit}-dirty" if changed.returncode == 0 and changed.stdout.strip() else commit
    except (OSError, subprocess.SubprocessError):
        return None


def run_sweep(store: Store, specs: Sequence[TrialSpec], *, progress: bool = True,
              export: str | Path | None = None, tensorboard: str | Path | None = None,
              executor: str = "local", workers: int | None = None,
              address: str | None = None) -> "Sweep":
    """Run a plan's pending trials with a progress display that is closed whatever happens."""
    from dio_bench.harness.progress import Progress

    bar = Progress(enabled=progress)
    try:
        return Sweep(store, specs, bar, export=export, tensorboard=tensorboard).run(
            executor, workers, address)
    finally:
        bar.close()


def _failed_row(spec: TrialSpec, err: BaseException) -> dict[str, Any]:
    last = traceback.extract_tb(err.__traceback__)[-1:] if err.__traceback__ else []
    where = f" ({last[0].filename.rsplit('/', 1)[-1]}:{last[0].lineno})" if last else ""
    return trial_row(spec, datetime.now(timezone.utc), status="failed",
                     error=f"{type(err).__name__}: {err}{where}")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, e.g. a container's or a batch
    job's share), not the machine's count: one trial per core, one torch thread each."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def execute(spec: TrialSpec, report: Callable[[int], None] | None = None,
            tensorboard: str | None = None) -> dict[str, Any]:
    """Run one trial; any exception becomes a failed row instead of stopping the sweep."""
    try:
        return run_trial(spec, report, tensorboard)
    except Exception as err:  # noqa: BLE001 - recorded, shown, retried on the next run
        return _failed_row(spec, err)


def _pool_worker(spec: TrialSpec, progress_q=None, tensorboard: str | None = None) -> dict[str, Any]:
    """One trial in a pool worker; progress goes to ``progress_q`` (or the worker's pipe to
    the driver, set up by :func:`_pool_init`)."""
    progress_q = progress_q if progress_q is not None else _WORKER_PROGRESS
    report = (lambda frames: progress_q.put((spec.trial_id, frames))) if progress_q else None
    return execute(spec, report, tensorboard)


def lock_file(store: Store) -> Path:
    """The file whose bytes lock a store's trials while a sweep runs them."""
    return store.path.with_name(store.path.name + ".locks")


def lock_offset(trial_id: str) -> int:
    """The byte of :func:`lock_file` that locks a trial (60 bits of its id)."""
    return int(trial_id[:15], 16)


class Sweep:
    """Runs the pending trials of a plan and writes each finished one to the store
    (``tensorboard``: a directory for each trial's training curves, see :func:`run_trial`)."""

    def __init__(self, store: Store, specs: Sequence[TrialSpec], progress=None,
                 export: str | Path | None = None, tensorboard: str | Path | None = None):
        self.store = store
        self.tensorboard = str(tensorboard) if tensorboard is not None else None
        self.specs = list(specs)
        self.export = Path(export) if export is not None else None
        # done in the store, or in the export a sweep grows (a later session resumes from it)
        stored, exported = store.done_ids(), export_mod.done_ids(self.export)
        done = stored | exported
        # the plan's trials the store finished but the export lacks: they join it (run())
        self._unexported = ({s.trial_id for s in self.specs} & (stored - exported)
                            if self.export is not None else set())
        self.pending = [s for s in self.specs if s.trial_id not in done]
        self._by_id = {s.trial_id: s for s in self.pending}
        self.skipped = len(self.specs) - len(self.pending)
        self.failed: list[dict[str, Any]] = []
        self.progress = progress
        self.commit = code_version()
        #: the trials another sweep into this store holds (left to it), and the file of ours
        self.elsewhere = 0
        self._locks: Any = None

    def _finish(self, row: dict[str, Any]) -> None:
        episodes = row.pop("episodes", [])
        model = row.pop("model", None)
        row["git_commit"] = self.commit
        if model is not None:
            self.store.write_model(row["trial_id"], model)  # before the row: never a row without
        self.store.write(row, episodes)
        if self.export is not None and row["status"] == "done":
            export_mod.merge(self.export, [export_mod.export_row(row)])
        if row["status"] == "failed":
            self.failed.append(row)
        if self.progress:
            self.progress.finish(row)

    def run(self, executor: str = "local", workers: int | None = None,
            address: str | None = None) -> "Sweep":
        if executor not in EXECUTORS:
            raise DioError(f"unknown executor {executor!r} (choose from {', '.join(EXECUTORS)})")
        self._export_stored()
        self._claim()
        if self.progress:
            self.progress.start(self.specs, self.pending)
        if not self.pending:
            return self
        workers = max(1, workers or available_cores())
        if executor == "ray":
            self._run_ray(address, workers)
        elif workers == 1 or len(self.pending) == 1:
            for spec in self.pending:
                if self.progress:
                    self.progress.begin(spec)
                report = (lambda f, s=spec: self.progress.update(s.trial_id, f)) if self.progress else None
                self._finish(execute(spec, report, self.tensorboard))
        else:
            self._run_pool(min(workers, len(self.pending)))
        return self

    def _claim(self) -> None:
        """Hold a lock on each pending trial for the sweep's lifetime, and leave to the other
        process the trials another sweep into the same store holds (two runs of one plan
        would otherwise both train every trial). The locks go with the process, however it
        ends; a claimed trial's leftover temporary model (a killed run's) is removed."""
        import fcntl

        try:  # one file, one locked byte per trial (a file per trial would need a descriptor
            # per trial: a plan of thousands would run out of them)
            self._locks = open(lock_file(self.store), "a")
        except OSError:
            return  # a read-only store trains nothing here anyway; its write fails in one line
        mine, elsewhere = [], 0
        for spec in self.pending:
            try:
                fcntl.lockf(self._locks, fcntl.LOCK_EX | fcntl.LOCK_NB, 1,
                            lock_offset(spec.trial_id))
            except OSError:
                elsewhere += 1
                continue
            if self.store.status(spec.trial_id) == "done":  # finished meanwhile
                continue
            model = self.store.model_path(spec.trial_id)
            model.with_name(f".{model.name}.tmp").unlink(missing_ok=True)
            mine.append(spec)
        self.skipped += len(self.pending) - len(mine)
        self.elsewhere = elsewhere
        self.pending = mine
        self._by_id = {s.trial_id: s for s in self.pending}

    def _export_stored(self) -> None:
        """Copy into the export the plan's trials that the store finished but the export lacks
        (e.g. `run` into the same store before `paper`): a sweep skips them, so without this
        a report read from the export would miss them and no rerun would add them."""
        if self._unexported:
            export_mod.merge(self.export, [r for r in export_mod.stored_rows(self.store)
                                           if r["trial_id"] in self._unexported])

    def _run_pool(self, workers: int) -> None:
        ctx = mp.get_context("spawn")  # no forked torch / ProbLog state in the workers
        # Progress travels over one pipe (small messages are atomic: no lock that a dying
        # worker could hold, and no Manager process that could outlive the driver). Each
        # worker dies with the driver (_pool_init), even when the driver is SIGKILLed.
        reader, writer = ctx.Pipe(duplex=False)
        progress_q = _PipeQueue(reader)
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_pool_init,
                                   initargs=(writer, os.getpid()))
        try:
            futures = {}
            for spec in self.pending:
                futures[pool.submit(_pool_worker, spec, None, self.tensorboard)] = spec
            started: set[str] = set()
            while futures:
                done, _ = wait(futures, timeout=0.25, return_when=FIRST_COMPLETED)
                self._drain(progress_q, started)
                for fut in done:
                    spec = futures.pop(fut)
                    self._drain(progress_q, started)
                    try:
                        row = fut.result()
                    except Exception as err:  # noqa: BLE001 - a worker that died
                        row = _failed_row(spec, err)
                    self._finish(row)
        except BaseException:
            _kill_pool(pool)  # Ctrl-C or an error: do not wait for the running trials
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            reader.close()
            writer.close()

    def _drain(self, progress_q, started: set[str]) -> None:
        while True:
            try:
                trial_id, frames = progress_q.get_nowait()
            except queue_mod.Empty:
                return
            if self.progress:
                if trial_id not in started:
                    started.add(trial_id)
                    self.progress.begin(self._by_id[trial_id])
                self.progress.update(trial_id, frames)

    def _run_ray(self, address: str | None, workers: int) -> None:
        try:
            import ray
        except ImportError:
            raise DioError("the ray executor needs the extra: pip install 'dio-bench[ray]'") from None
        started_here = not ray.is_initialized()
        # A local cluster started here shares the driver's fate: on Linux Ray starts its
        # processes (GCS, raylet, which owns the workers) with PR_SET_PDEATHSIG. Its agents
        # (dashboard, runtime-env) notice a dead raylet only about a minute later, though: a
        # reaper process, started first, ends every process of the cluster with the driver.
        reaper = _start_reaper() if started_here and not address else None
        try:
            if started_here:
                if address:
                    ray.init(address=address, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, log_to_driver=False, include_dashboard=False)
            try:
                self._run_ray_tasks(ray)
            finally:
                if started_here:
                    ray.shutdown()  # a normal end (or an error) stops the local cluster at once
        finally:
            if reaper is not None:
                reaper.kill()
                reaper.wait()

    def _run_ray_tasks(self, ray) -> None:
        remote = ray.remote(num_cpus=1, max_retries=2)(execute)
        refs = {remote.remote(spec, None, self.tensorboard): spec for spec in self.pending}
        for spec in self.pending:
            if self.progress:
                self.progress.begin(spec)
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                spec = refs.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - task failed after its retries
                    row = _failed_row(spec, err)
                self._finish(row)


# ------------------------------------------------------------------ workers die with the driver
#: in a pool worker: where progress goes (set by _pool_init)
_WORKER_PROGRESS: "_PipeReporter | None" = None


def _pool_init(writer, driver_pid: int) -> None:
    """Pool worker initializer: progress to the driver over ``writer``, and die with the
    driver — by the kernel's parent-death signal (Linux), and a watchdog thread that notices
    when the parent is no longer the driver (any POSIX system, and a second guard)."""
    global _WORKER_PROGRESS
    _WORKER_PROGRESS = _PipeReporter(writer)
    die_with_parent(driver_pid)


def die_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """End this process when ``parent_pid`` (its parent) dies, however it dies."""
    import ctypes
    import signal
    import threading
    import time

    if hasattr(signal, "SIGKILL"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # it died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="die-with-driver", daemon=True).start()


class _PipeReporter:
    """The worker's end: ``put((trial_id, frames))`` as one small (atomic) pipe write."""

    def __init__(self, writer):
        self.writer = writer

    def put(self, item) -> None:
        try:
            self.writer.send(item)
        except (BrokenPipeError, OSError):
            pass  # the driver is gone: the watchdog ends this process


class _PipeQueue:
    """The driver's end, read like a queue: ``get_nowait()`` raises ``queue.Empty``."""

    def __init__(self, reader):
        self.reader = reader

    def get_nowait(self):
        try:
            if self.reader.poll():
                return self.reader.recv()
        except (EOFError, OSError):
            pass
        raise queue_mod.Empty


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    for process in list(getattr(pool, "_processes", {}).values()):
        try:
            process.kill()
        except (OSError, AttributeError):
            pass


#: the reaper (a separate interpreter, no imports of dio_bench): records the driver's
#: descendants twice a second and SIGKILLs them all once the driver (its parent) is gone
_REAPER_SOURCE = r"""
import os, signal, sys, time

driver, me = int(sys.argv[1]), os.getpid()


def stat(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1]), int(fields[19])  # state, ppid, start time


def tree():
    children = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = stat(int(entry))
            if st is not None:
                children.setdefault(st[1], []).append((int(entry), st[2]))
    out, stack = {}, [driver]
    while stack:
        for pid, start in children.get(stack.pop(), []):
            if pid != me:
                out[pid] = start
                stack.append(pid)
    return out


known = {}
while os.getppid() == driver:
    known = {p: s for p, s in known.items() if (stat(p) or ("", 0, -1))[2] == s}
    known.update(tree())
    time.sleep(0.5)
for pid, start in known.items():
    st = stat(pid)
    if st is not None and st[2] == start:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
"""


def _start_reaper() -> subprocess.Popen | None:
    """A process that ends every descendant of this driver when the driver dies (Linux)."""
    if not os.path.isdir("/proc/self"):
        return None
    import sys

    try:
        return subprocess.Popen([sys.executable, "-c", _REAPER_SOURCE, str(os.getpid())],
                                stdin=subprocess.DEVNULL, close_fds=True)
    except OSError:
        return None
