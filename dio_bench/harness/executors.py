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


def code_version() -> str | None:
    """The commit of the code that runs, ``-dirty`` when it has uncommitted changes (taken
    once by the driver, when a sweep starts: its workers run the code imported then). None
    for an installed copy: a wheel in site-packages is no checkout, even inside one."""
    here = Path(__file__).resolve().parent
    try:
        tracked = subprocess.run(["git", "ls-files", "--error-unmatch", "executors.py"],
                                 capture_output=True, cwd=here, timeout=5).returncode == 0
        if not tracked:
            return None
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"],
                             capture_output=True, text=True, timeout=5, cwd=here)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _failed_row(spec: TrialSpec, err: BaseException) -> dict[str, Any]:
    last = traceback.extract_tb(err.__traceback__)[-1:] if err.__traceback__ else []
    where = f" ({last[0].filename.rsplit('/', 1)[-1]}:{last[0].lineno})" if last else ""
    return trial_row(spec, datetime.now(timezone.utc), status="failed",
                     error=f"{type(err).__name__}: {err}{where}")


def execute(spec: TrialSpec, report: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run one trial; any exception becomes a failed row instead of stopping the sweep."""
    try:
        return run_trial(spec, report)
    except Exception as err:  # noqa: BLE001 - recorded, shown, retried on the next run
        return _failed_row(spec, err)


def _pool_worker(spec: TrialSpec, progress_q) -> dict[str, Any]:
    return execute(spec, lambda frames: progress_q.put((spec.trial_id, frames)))


class Sweep:
    """Runs the pending trials of a plan and writes each finished one to the store."""

    def __init__(self, store: Store, specs: Sequence[TrialSpec], progress=None,
                 export: str | Path | None = None):
        self.store = store
        self.specs = list(specs)
        self.export = Path(export) if export is not None else None
        # done in the store, or in the export a sweep grows (a later session resumes from it)
        done = store.done_ids() | export_mod.done_ids(self.export)
        self.pending = [s for s in self.specs if s.trial_id not in done]
        self._by_id = {s.trial_id: s for s in self.pending}
        self.skipped = len(self.specs) - len(self.pending)
        self.failed: list[dict[str, Any]] = []
        self.progress = progress
        self.commit = code_version()

    def _finish(self, row: dict[str, Any]) -> None:
        episodes = row.pop("episodes", [])
        row["git_commit"] = self.commit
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
        if self.progress:
            self.progress.start(self.specs, self.pending)
        if not self.pending:
            return self
        workers = max(1, workers or os.cpu_count() or 1)
        if executor == "ray":
            self._run_ray(address, workers)
        elif workers == 1 or len(self.pending) == 1:
            for spec in self.pending:
                if self.progress:
                    self.progress.begin(spec)
                report = (lambda f, s=spec: self.progress.update(s.trial_id, f)) if self.progress else None
                self._finish(execute(spec, report))
        else:
            self._run_pool(min(workers, len(self.pending)))
        return self

    def _run_pool(self, workers: int) -> None:
        ctx = mp.get_context("spawn")  # no forked torch / ProbLog state in the workers
        with ctx.Manager() as manager, ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            progress_q = manager.Queue()
            futures = {}
            for spec in self.pending:
                futures[pool.submit(_pool_worker, spec, progress_q)] = spec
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
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, log_to_driver=False, include_dashboard=False)
        remote = ray.remote(num_cpus=1, max_retries=2)(execute)
        refs = {remote.remote(spec): spec for spec in self.pending}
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
