"""One progress display for a sweep: trials done/total, aggregate frames/s and ETA, plus a line
per running trial (tqdm, on stderr so the leaderboard on stdout stays clean)."""

from __future__ import annotations

import sys
from typing import Any, Sequence

from tqdm import tqdm

from dio_bench.harness.trial import TrialSpec


class Progress:
    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self._bars: dict[str, tqdm] = {}
        self._frames: dict[str, int] = {}
        self._planned: dict[str, int] = {}
        self.main: tqdm | None = None
        self.done = 0
        self.total = 0

    def start(self, specs: Sequence[TrialSpec], pending: Sequence[TrialSpec]) -> None:
        self.total = len(specs)
        self.done = len(specs) - len(pending)
        self._planned = {s.trial_id: s.frames for s in pending}
        if self.enabled and pending:
            self.main = tqdm(total=sum(self._planned.values()), unit="frame", unit_scale=True,
                             desc=self._desc(), file=sys.stderr, dynamic_ncols=True,
                             mininterval=1.0, position=0)

    def _desc(self) -> str:
        return f"trials {self.done}/{self.total}"

    def begin(self, spec: TrialSpec) -> None:
        self._frames[spec.trial_id] = 0
        if self.enabled:
            self._bars[spec.trial_id] = tqdm(total=spec.frames, desc=spec.label(), unit="frame",
                                             unit_scale=True, leave=False, file=sys.stderr,
                                             dynamic_ncols=True, mininterval=1.0,
                                             position=len(self._bars) + 1)

    def update(self, trial_id: str, frames: int) -> None:
        delta = frames - self._frames.get(trial_id, 0)
        self._frames[trial_id] = frames
        if trial_id in self._bars:
            self._bars[trial_id].update(delta)
        if self.main:
            self.main.update(delta)

    def finish(self, row: dict[str, Any]) -> None:
        trial_id = row["trial_id"]
        self.done += 1
        if self.main:
            # a trial that converged early (or failed) frees the rest of its planned frames
            self.main.total -= self._planned.get(trial_id, 0) - self._frames.get(trial_id, 0)
            self.main.set_description(self._desc())
            self.main.refresh()
        bar = self._bars.pop(trial_id, None)
        if bar:
            bar.close()
        if row["status"] == "failed" and self.enabled:
            tqdm.write(f"trial failed: {row['scenario']} α={row['alpha']:g} seed={row['seed']}: "
                       f"{row['error']}", file=sys.stderr)

    def close(self) -> None:
        for bar in self._bars.values():
            bar.close()
        if self.main:
            self.main.close()
