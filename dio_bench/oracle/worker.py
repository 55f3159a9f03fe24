"""The child process of :mod:`dio_bench.oracle.bounded`: runs ProbLog for the parent.

``python -m dio_bench.oracle.worker PARENT_PID``. It reads requests (length-prefixed JSON) on
its standard input and answers on its standard output; the file descriptors are moved aside
first, so that whatever ProbLog prints (``write/1`` of a trusted pack) goes to stderr and never
into the protocol. Requests:

* ``{"op": "compile", "program", "labels", "atoms", "fixed", "trusted", "coins"}``: a traced
  circuit (an ``.npz`` frame with the flat circuit's arrays); ``coins``: annotated
  disjunctions as independent coins, the vtree minimised;
* ``{"op": "query", "program", "labels", "trusted"}``: ProbLog's probabilities of the labels;
* ``{"op": "inputs", "program", "trusted"}``: the answers of ``dio_input(X)``.

Every request carries ``memory_mb``: the soft address-space limit is set to the worker's idle
size plus that much for the request's duration. A ``{"event": "grounded"}`` message is sent
when grounding is done. The worker exits at end of input, and when its parent dies.
"""

from __future__ import annotations

import ctypes
import gc
import io
import json
import os
import resource
import signal
import struct
import sys
import threading
import time

_HEADER = struct.Struct(">cQ")
#: a worker that has grown this much beyond its idle size asks to be replaced
_RECYCLE_BYTES = 512 << 20


def _die_with_parent(parent: int) -> None:
    try:  # Linux: SIGKILL when the parent (thread) dies, even by SIGKILL
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(0)

    def watch() -> None:  # elsewhere (and as a second guard): poll the parent
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _vm_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


class _Channel:
    def __init__(self, rfd: int, wfd: int):
        self.rfd, self.wfd = rfd, wfd

    def _read(self, n: int) -> bytes | None:
        buf = bytearray()
        while len(buf) < n:
            chunk = os.read(self.rfd, n - len(buf))
            if not chunk:
                return None
            buf += chunk
        return bytes(buf)

    def receive(self) -> dict | None:
        head = self._read(_HEADER.size)
        if head is None:
            return None
        _kind, size = _HEADER.unpack(head)
        payload = self._read(size)
        return None if payload is None else json.loads(payload)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.wfd, view):]

    def send(self, header: dict, arrays: dict | None = None) -> None:
        if not arrays:
            payload = json.dumps(header).encode()
            self._write(_HEADER.pack(b"J", len(payload)) + payload)
            return
        import numpy as np

        buf = io.BytesIO()
        np.savez(buf, _header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
        payload = buf.getvalue()
        self._write(_HEADER.pack(b"Z", len(payload)) + payload)


def _problog_line(err: Exception) -> int | None:
    loc = getattr(err, "location", None)
    if isinstance(loc, tuple) and len(loc) >= 2 and isinstance(loc[1], int):
        return loc[1]
    return None


def _handle(request: dict, channel: _Channel) -> tuple[dict, dict | None]:
    from problog import get_evaluatable
    from problog.logic import Term
    from problog.program import PrologString

    from dio_bench.oracle.compiled import Circuit, trace_circuit
    from dio_bench.oracle.safety import make_engine

    op = request["op"]
    trusted = bool(request.get("trusted"))
    grounded = lambda: channel.send({"event": "grounded"})  # noqa: E731
    if op == "compile":
        circuit = trace_circuit(request["program"], request["labels"], request["atoms"],
                                [(a, float(p)) for a, p in request["fixed"]],
                                make_engine(trusted, grounded), bool(request.get("coins")))
        arrays = {k: getattr(circuit, k) for k in Circuit.ARRAYS}
        return {"event": "done", "n_nodes": circuit.n_nodes}, arrays
    if op == "query":
        engine = make_engine(trusted, grounded)
        result = get_evaluatable("sdd").create_from(
            PrologString(request["program"]), engine=engine).evaluate()
        by_name = {str(term): float(p) for term, p in result.items()}
        return {"event": "done", "values": [by_name.get(l, 0.0) for l in request["labels"]]}, None
    if op == "inputs":
        engine = make_engine(trusted)
        db = engine.prepare(PrologString(request["program"]))
        answers = engine.query(db, Term("dio_input", None))
        atoms = [[str(atom), bool(atom.is_ground())] for (atom,) in answers]
        return {"event": "done", "atoms": atoms}, None
    if op == "ping":
        return {"event": "done"}, None
    raise ValueError(f"unknown request {op!r}")


def main(argv: list[str]) -> int:
    parent = int(argv[1]) if len(argv) > 1 else os.getppid()
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when this one stops
    rfd, wfd = os.dup(0), os.dup(1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(2, 1)  # prints go to stderr, never into the protocol
    channel = _Channel(rfd, wfd)

    import numpy  # noqa: F401 - the idle size includes what every request needs
    import problog  # noqa: F401
    from problog.errors import ProbLogError

    import dio_bench.oracle.compiled  # noqa: F401
    import dio_bench.oracle.safety  # noqa: F401

    gc.collect()
    idle_vm, idle_rss = _vm_bytes(), _rss_bytes()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    channel.send({"event": "ready", "pid": os.getpid()})
    while True:
        request = channel.receive()
        if request is None:
            return 0
        if request.get("cwd"):
            try:
                os.chdir(request["cwd"])
            except OSError:
                pass
        memory = int(request.get("memory_mb") or 0) << 20
        if memory and idle_vm:
            limit = idle_vm + memory
            resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY
                                                    else min(limit, hard), hard))
        reply, arrays, recycle = None, None, False
        try:
            reply, arrays = _handle(request, channel)
        except MemoryError:
            resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
            reply, recycle = {"event": "memory"}, True
        except RecursionError:
            reply = {"event": "error", "kind": "recursion",
                     "message": "grounding exceeded the recursion limit (unbounded recursion?)"}
            recycle = True
        except ProbLogError as err:
            msg = getattr(err, "base_message", None) or str(err)
            reply = {"event": "error", "kind": "problog", "message": " ".join(str(msg).split()),
                     "line": _problog_line(err)}
        except Exception as err:  # noqa: BLE001 - reported to the parent as one line
            reply = {"event": "error", "kind": "internal",
                     "message": f"{type(err).__name__}: {' '.join(str(err).split())}"}
        finally:
            resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        if _rss_bytes() - idle_rss > _RECYCLE_BYTES:
            gc.collect()  # (only then: a collection costs milliseconds)
            recycle = recycle or _rss_bytes() - idle_rss > _RECYCLE_BYTES
        reply["recycle"] = recycle
        channel.send(reply, arrays)
        if recycle:
            return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
