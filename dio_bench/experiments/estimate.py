"""What a plan still needs: planned, done and pending trials, and the time left, estimated from
the wall-clock times of finished trials (``dio-bench run|paper --dry-run``).

A sweep that does not fit one sitting is resumed; this says how many sittings it needs before
any of them starts. Each pending trial is priced by the median ``wall_s`` of the finished
trials most like it, in this order of preference:

1. ``arm``: the same scenario setting, algorithm, method and frames;
2. ``setting``: the same scenario setting, algorithm and frames (any method);
3. ``family``: the family's median seconds per frame for that algorithm, times the frames
   (a rough guess for a setting never run: a larger grid costs more per frame);
4. none: no estimate, and the line says so.

Wall times are those measured with the parallelism the trials ran with (one trial per core,
a worker per core), so the estimate for ``W`` workers is the sum over pending trials / ``W``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import pandas as pd

from dio_bench.harness.plan import row_key


#: the ways a pending trial is priced, most similar first
BASES = ("arm", "setting", "family")


@dataclass(frozen=True)
class Line:
    """One group of the plan: a scenario setting, an algorithm and a frame budget."""

    name: str
    algo: str
    frames: int
    planned: int
    done: int
    #: estimated seconds of the pending trials, one after another (None: no basis at all)
    seconds: float | None
    #: how the pending trials were priced (``arm``, ``setting``, ``family``; several joined)
    basis: str
    unpriced: int

    @property
    def pending(self) -> int:
        return self.planned - self.done

    def time_left(self, workers: int) -> str:
        """The pending trials' estimated time shared by ``workers``: "–" when none is pending."""
        if self.pending == 0:
            return "–"
        if self.seconds is None:
            return "unknown"
        return ("≈ " + hours(self.seconds / workers)
                + (f" (+{self.unpriced} unpriced)" if self.unpriced else ""))


def _medians(done: pd.DataFrame, keys: list[str], value: pd.Series) -> dict[tuple, float]:
    if done.empty:
        return {}
    # grouped by two keys or more: every key is a tuple
    return {k: float(v) for k, v in value.groupby([done[c] for c in keys]).median().items()}


def estimate(planned: Sequence[Any], finished: pd.DataFrame,
             is_done: Callable[[Any], bool] | None = None) -> list[Line]:
    """Group the ``planned`` trials (cells or specs: anything with ``name``, ``family``,
    ``algo``, ``method`` and ``frames``) and price their pending ones from ``finished``
    (export rows of done trials: at least name, family, method, algo, frames and wall_s).

    ``is_done`` says whether a planned trial is finished; by default a cell is done when an
    export row holds its key (:func:`~dio_bench.harness.plan.row_key`), which is what a report
    asks. ``dio-bench run --dry-run`` asks by trial id instead: a trial whose identity changed
    here (say, another library version) is pending for the planner.
    """
    cols = ["name", "family", "method", "algo", "frames", "wall_s"]
    done = (finished[cols].dropna(subset=["wall_s"]) if not finished.empty
            else pd.DataFrame(columns=cols))
    done = done.assign(frames=done["frames"].astype(int), wall_s=done["wall_s"].astype(float))
    by_arm = _medians(done, ["name", "algo", "method", "frames"], done["wall_s"])
    by_setting = _medians(done, ["name", "algo", "frames"], done["wall_s"])
    per_frame = _medians(done, ["family", "algo"], done["wall_s"] / done["frames"])
    if is_done is None:
        keys = ({row_key(r) for r in finished.to_dict("records")} if not finished.empty
                else set())
        is_done = lambda c: c.key() in keys  # noqa: E731

    groups: dict[tuple[str, str, int], list[Any]] = {}
    for s in planned:
        groups.setdefault((s.name, s.algo, s.frames), []).append(s)
    lines = []
    for (name, algo, frames), members in groups.items():
        family = members[0].family
        seconds, bases, unpriced = 0.0, [], 0
        pending = [s for s in members if not is_done(s)]
        for s in pending:
            for basis, price in (("arm", by_arm.get((name, algo, s.method, frames))),
                                 ("setting", by_setting.get((name, algo, frames))),
                                 ("family", (per_frame[(family, algo)] * frames
                                             if (family, algo) in per_frame else None))):
                if price is not None:
                    seconds += price
                    bases.append(basis)
                    break
            else:
                unpriced += 1
        lines.append(Line(name, algo, frames, len(members), len(members) - len(pending),
                          None if pending and unpriced == len(pending) else seconds,
                          "+".join(b for b in BASES if b in bases) or "–", unpriced))
    return lines


def total(lines: Iterable[Line]) -> Line:
    """The lines summed: every trial planned, done and unpriced, and the seconds of those
    that could be priced (0 where none could)."""
    lines = list(lines)
    return Line("total", "", 0, sum(ln.planned for ln in lines), sum(ln.done for ln in lines),
                sum(ln.seconds or 0.0 for ln in lines), "", sum(ln.unpriced for ln in lines))


def hours(seconds: float) -> str:
    """A duration as minutes, or as hours from one hour on."""
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def format_estimate(lines: Iterable[Line], workers: int) -> str:
    """The plan's table: per group, planned/done/pending and the time left at ``workers``."""
    lines = list(lines)
    head = ("scenario", "algo", "frames", "planned", "done", "pending",
            f"time left @{workers} workers", "priced by")
    rows = [(ln.name, ln.algo, f"{ln.frames:,}", str(ln.planned), str(ln.done), str(ln.pending),
             ln.time_left(workers), ln.basis) for ln in lines]
    width = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    out = ["  ".join(c.ljust(w) for c, w in zip(r, width)).rstrip() for r in [head, *rows]]
    t = total(lines)
    line = (f"total: {t.planned} trials, {t.done} done, {t.pending} pending; "
            f"≈ {hours(t.seconds / workers)} at {workers} workers")
    if t.unpriced:
        line += f", plus {t.unpriced} trial(s) with no finished trial to price them by"
    return "\n".join(out + [line])
