"""One progress display for a sweep: trials done/total, aggregate frames/s and ETA, plus a line
per running trial (on stderr so the leaderboard on stdout stays clean).

On a terminal that is tqdm's bars. Anywhere else (a log file, CI, ``nohup``) there are no
cursor-control sequences at all: plain lines, one when the sweep starts, one per finished
trial, and in between at most one every ``interval_s`` seconds (default 30) with the sweep's
frames, rate and ETA.
"""

from __future__ import annotations

import sys
import time
from typing import IO, TYPE_CHECKING, Any, Callable, Sequence

from tqdm import tqdm

if TYPE_CHECKING:
    from dio_bench.harness.spec import TrialSpec

#: seconds between two plain progress lines (non-terminal output)
INTERVAL_S = 30.0


class Progress:
    def __init__(self, enabled: bool = True, stream: IO[str] | None = None,
                 interactive: bool | None = None, interval_s: float = INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        """``interactive``: tqdm bars (default: when the stream is a terminal)."""
        self.enabled = enabled
        self._stream = stream
        self._interactive = interactive
        self.interval_s = interval_s
        self._clock = clock
        self._bars: dict[str, tqdm] = {}
        self._frames: dict[str, int] = {}
        self._planned: dict[str, int] = {}
        self._labels: dict[str, str] = {}
        self._running: set[str] = set()
        self.main: tqdm | None = None
        self.done = 0
        self.total = 0
        self._t0 = self._last = 0.0

    @property
    def stream(self) -> IO[str]:
        return self._stream if self._stream is not None else sys.stderr

    @property
    def interactive(self) -> bool:
        if self._interactive is None:
            isatty = getattr(self.stream, "isatty", None)
            try:
                self._interactive = bool(isatty and isatty())
            except (ValueError, OSError):  # a closed stream
                self._interactive = False
        return self._interactive

    def _line(self, text: str) -> None:
        try:
            print(text, file=self.stream, flush=True)
        except (ValueError, OSError):
            pass  # progress never stops a sweep

    def start(self, specs: Sequence[TrialSpec], pending: Sequence[TrialSpec]) -> None:
        self.total = len(specs)
        self.done = len(specs) - len(pending)
        self._planned = {s.trial_id: s.frames for s in pending}
        self._labels = {s.trial_id: s.label() for s in pending}
        self._t0 = self._last = self._clock()
        if not (self.enabled and pending):
            return
        if self.interactive:
            self.main = tqdm(total=sum(self._planned.values()), unit="frame", unit_scale=True,
                             desc=self._desc(), file=self.stream, dynamic_ncols=True,
                             mininterval=1.0, position=0)
        else:
            self._line(f"progress: {len(pending)} trials to run ({self.done} of {self.total} "
                       f"done already), {_count(sum(self._planned.values()))} frames")

    def _desc(self) -> str:
        return f"trials {self.done}/{self.total}"

    def begin(self, spec: TrialSpec) -> None:
        self._frames[spec.trial_id] = 0
        self._running.add(spec.trial_id)
        self._labels.setdefault(spec.trial_id, spec.label())
        if self.enabled and self.interactive:
            self._bars[spec.trial_id] = tqdm(total=spec.frames, desc=spec.label(), unit="frame",
                                             unit_scale=True, leave=False, file=self.stream,
                                             dynamic_ncols=True, mininterval=1.0,
                                             position=len(self._bars) + 1)

    def update(self, trial_id: str, frames: int) -> None:
        delta = frames - self._frames.get(trial_id, 0)
        self._frames[trial_id] = frames
        if trial_id in self._bars:
            self._bars[trial_id].update(delta)
        if self.main:
            self.main.update(delta)
        if self.enabled and not self.interactive:
            now = self._clock()
            if now - self._last >= self.interval_s:
                self._last = now
                self._line(self._status(now))

    def _status(self, now: float) -> str:
        frames = sum(self._frames.values())
        planned = sum(self._planned.values())
        elapsed = max(now - self._t0, 1e-9)
        rate = frames / elapsed
        eta = f", ETA {_duration((planned - frames) / rate)}" if rate > 0 and planned > frames else ""
        return (f"progress: trials {self.done}/{self.total} ({len(self._running)} running), "
                f"frames {_count(frames)}/{_count(planned)}, {_count(rate)} frames/s{eta}")

    def finish(self, row: dict[str, Any]) -> None:
        trial_id = row["trial_id"]
        self.done += 1
        self._running.discard(trial_id)
        # a trial that converged early (or failed) frees the rest of its planned frames
        freed = self._planned.get(trial_id, 0) - self._frames.get(trial_id, 0)
        if trial_id in self._planned:
            self._planned[trial_id] -= freed
        if self.main:
            self.main.total -= freed
            self.main.set_description(self._desc())
            self.main.refresh()
        bar = self._bars.pop(trial_id, None)
        if bar:
            bar.close()
        if not self.enabled:
            return
        label = self._labels.get(trial_id, trial_id)
        failed = row.get("status") == "failed"
        if self.interactive:
            if failed:
                tqdm.write(f"trial failed: {label}: {row.get('error')}", file=self.stream)
            return
        wall = row.get("wall_s")
        took = f" in {_duration(wall)}" if isinstance(wall, (int, float)) else ""
        what = f"failed: {row.get('error')}" if failed else f"done{took}"
        self._line(f"trial {self.done}/{self.total} {what} ({label})")

    def close(self) -> None:
        for bar in self._bars.values():
            bar.close()
        if self.main:
            self.main.close()


def _count(n: float) -> str:
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.3g}{unit}"
    return f"{n:.0f}"


def _duration(seconds: float) -> str:
    seconds = max(int(seconds), 0)
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")
