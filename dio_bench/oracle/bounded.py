"""Bounded ProbLog work: grounding and compilation in a child process, under a time and a memory
limit, from any thread.

Why a child process: ProbLog has no step limit and its grounding and SDD compilation can run
for hours or take gigabytes (a pack with four moving objects on a 4x4 board took 11 minutes and
8 GB to compile its first circuit). Nothing inside one Python process can stop that soundly: a
``SIGALRM`` alarm works only in the main thread and raises wherever the interpreter happens to
be (inside a weakref callback it cannot even be caught), and a thread cannot be killed. A child
process can: it is killed (SIGKILL) at the deadline, and its address space is capped with
``setrlimit(RLIMIT_AS)``, so it gets a ``MemoryError`` (or dies) instead of exhausting the
machine. The parent only ever sees a result, an error, or :class:`LimitExceeded`.

How: a small pool of long-lived workers (``python -m dio_bench.oracle.worker``, started once,
~0.3 s, and reused), each speaking length-prefixed frames over pipes: JSON requests in, JSON or
``.npz`` replies out (no pickle in either direction). The deadline is enforced by the parent
with ``select`` on the reply pipe, so it works in every thread. A worker dies with its parent
(``PR_SET_PDEATHSIG`` plus a parent-pid watch) and is replaced after a kill, a memory error or
when it has grown.

Limits: :class:`Limits` — per request ``seconds`` (default 30, ``$DIO_BENCH_COMPILE_LIMIT_S``)
and ``memory_mb`` of growth over the worker's idle footprint (default 4096,
``$DIO_BENCH_COMPILE_MEMORY_MB``).
"""

from __future__ import annotations

import atexit
import io
import json
import os
import select
import struct
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from dio_bench.errors import DioError

DEFAULT_LIMIT_S = 30.0
DEFAULT_MEMORY_MB = 4096
LIMIT_ENV = "DIO_BENCH_COMPILE_LIMIT_S"
MEMORY_ENV = "DIO_BENCH_COMPILE_MEMORY_MB"
#: seconds a fresh worker may take to start (imports); not counted against a request's limit
STARTUP_S = 60.0
#: idle workers kept for reuse
MAX_IDLE = 2

_HEADER = struct.Struct(">cQ")  # frame: kind (b"J" JSON, b"Z" npz), payload length


@dataclass(frozen=True)
class Limits:
    """Per request: wall-clock seconds, and MB the worker may grow beyond its idle size."""

    seconds: float = DEFAULT_LIMIT_S
    memory_mb: int = DEFAULT_MEMORY_MB

    @classmethod
    def resolve(cls, seconds: float | None = None, memory_mb: int | None = None) -> "Limits":
        """Explicit values, else the environment, else the defaults."""
        if seconds is None:
            seconds = _env_number(LIMIT_ENV, DEFAULT_LIMIT_S)
        if memory_mb is None:
            memory_mb = int(_env_number(MEMORY_ENV, DEFAULT_MEMORY_MB))
        if not seconds > 0:
            raise DioError(f"the compile time limit must be > 0 s, got {seconds}")
        if not memory_mb > 0:
            raise DioError(f"the compile memory limit must be > 0 MB, got {memory_mb}")
        return cls(float(seconds), int(memory_mb))


def _env_number(name: str, default: float) -> float:
    raw = os.environ.get(name, "").strip()
    if not raw:
        return default
    try:
        return float(raw)
    except ValueError:
        raise DioError(f"${name} must be a number, got {raw!r}") from None


class LimitExceeded(Exception):
    """The work did not finish within its limits (``cause``: ``"time"`` or ``"memory"``);
    ``phase`` says whether grounding had finished (``"compilation"``) or not (``"grounding"``)."""

    def __init__(self, cause: str, phase: str, limits: Limits, detail: str = ""):
        self.cause, self.phase, self.limits = cause, phase, limits
        if cause == "time":
            msg = f"{phase} did not finish within {limits.seconds:g} s"
            if phase == "grounding":
                msg += " (unbounded recursion?)"
        else:
            msg = f"{phase} exceeded the memory limit of {limits.memory_mb} MB"
        super().__init__(msg + (f" ({detail})" if detail else ""))


class WorkerError(Exception):
    """ProbLog (or the pack) failed in the worker: ``kind`` is ``"problog"``, ``"recursion"``
    or ``"internal"``; ``line`` is the line in the program text, when ProbLog gave one."""

    def __init__(self, message: str, kind: str = "problog", line: int | None = None):
        super().__init__(message)
        self.kind, self.line = kind, line


class _Died(Exception):
    pass


class _Worker:
    def __init__(self) -> None:
        env = dict(os.environ)
        # one thread per library and few malloc arenas: the address-space cap then measures the
        # work, not thread stacks and arenas
        env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   MALLOC_ARENA_MAX="2")
        here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [here, env.get("PYTHONPATH")]))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dio_bench.oracle.worker", str(os.getpid())],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, close_fds=True, bufsize=0)
        self._rfd = self.proc.stdout.fileno()
        self._buf = bytearray()
        try:
            ready = self.receive(time.monotonic() + STARTUP_S)
        except _Died:
            ready = None
        if ready is None or ready[0].get("event") != "ready":
            self.kill()
            raise DioError(f"the ProbLog worker process did not start "
                           f"(exit status {self.proc.returncode})")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, request: dict[str, Any]) -> None:
        payload = json.dumps(request).encode()
        try:
            self.proc.stdin.write(_HEADER.pack(b"J", len(payload)) + payload)
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            raise _Died() from None

    def _fill(self, n: int, deadline: float) -> bool:
        while len(self._buf) < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            ready, _, _ = select.select([self._rfd], [], [], remaining)
            if not ready:
                return False
            chunk = os.read(self._rfd, max(n - len(self._buf), 1 << 16))
            if not chunk:
                raise _Died()
            self._buf += chunk
        return True

    def receive(self, deadline: float) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
        """The next message (header, arrays), None at the deadline; raises _Died at EOF."""
        if not self._fill(_HEADER.size, deadline):
            return None
        kind, size = _HEADER.unpack(bytes(self._buf[:_HEADER.size]))
        if not self._fill(_HEADER.size + size, deadline):
            return None
        payload = bytes(self._buf[_HEADER.size:_HEADER.size + size])
        del self._buf[:_HEADER.size + size]
        if kind == b"J":
            return json.loads(payload), {}
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return json.loads(arrays.pop("_header").tobytes()), arrays

    def kill(self) -> None:
        try:
            self.proc.kill()
        except OSError:
            pass
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass

    def close(self) -> None:
        """Let an idle worker exit on end of input (a kill if it does not)."""
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=2)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self.kill()


class _Pool:
    """Idle workers for reuse. Workers are started by one long-lived thread, because Linux's
    parent-death signal fires when the *thread* that started a child ends."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._idle: list[_Worker] = []
        self._all: set[_Worker] = set()
        self._spawner: ThreadPoolExecutor | None = None

    def acquire(self) -> _Worker:
        with self._lock:
            while self._idle:
                worker = self._idle.pop()
                if worker.alive():
                    return worker
                self._all.discard(worker)
                worker.kill()
            if self._spawner is None:
                self._spawner = ThreadPoolExecutor(1, thread_name_prefix="dio-worker-spawner")
            spawner = self._spawner
        worker = spawner.submit(_Worker).result()
        with self._lock:
            self._all.add(worker)
        return worker

    def release(self, worker: _Worker, healthy: bool) -> None:
        with self._lock:
            if healthy and worker.alive() and len(self._idle) < MAX_IDLE:
                self._idle.append(worker)
                return
            self._all.discard(worker)
        worker.kill() if not healthy else worker.close()

    def shutdown(self) -> None:
        with self._lock:
            workers, self._idle, self._all = list(self._all), [], set()
        for worker in workers:
            worker.kill()

    def forget(self) -> None:
        """In a forked child: the workers belong to the parent; start afresh."""
        self._lock = threading.Lock()
        self._idle, self._all, self._spawner = [], set(), None

    def size(self) -> int:
        return len(self._all)


_POOL = _Pool()
atexit.register(_POOL.shutdown)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_POOL.forget)


def run(request: dict[str, Any], limits: Limits,
        on_event: Callable[[dict[str, Any]], None] | None = None
        ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run one request in a worker within ``limits``: the reply (header, arrays).

    Raises :class:`LimitExceeded` past a limit, :class:`WorkerError` when ProbLog failed.
    """
    try:  # (relative file names in a trusted pack resolve as they would in this process)
        cwd = os.getcwd()
    except OSError:
        cwd = None
    request = dict(request, memory_mb=limits.memory_mb, cwd=cwd)
    worker = _POOL.acquire()
    try:
        worker.send(request)
    except _Died:  # it died while idle (killed from outside): once more with a fresh one
        _POOL.release(worker, healthy=False)
        worker = _POOL.acquire()
        try:
            worker.send(request)
        except _Died:
            _POOL.release(worker, healthy=False)
            raise DioError("the ProbLog worker process died before it was asked anything") from None
    keep, phase = False, "grounding"
    try:
        deadline = time.monotonic() + limits.seconds
        while True:
            msg = worker.receive(deadline)
            if msg is None:
                raise LimitExceeded("time", phase, limits)
            header, arrays = msg
            if header.get("event") != "grounded":
                break
            phase = "compilation" if request.get("op") == "compile" else "evaluation"
            if on_event is not None:
                on_event(header)
        if header.get("event") == "memory":
            raise LimitExceeded("memory", header.get("phase") or phase, limits)
        keep = not header.get("recycle")
    except _Died:
        code = worker.proc.wait()
        raise LimitExceeded("memory", phase, limits,
                            f"the worker died with exit status {code}") from None
    finally:
        _POOL.release(worker, keep)
    if header.get("event") == "error":
        raise WorkerError(header.get("message") or "?", header.get("kind", "problog"),
                          header.get("line"))
    return header, arrays
