"""Results as pandas DataFrames, for your own analysis (``docs/analysis.md``).

>>> from dio_bench import results
>>> r = results("dio-results.sqlite")          # or an export: results("leaderboards/trials.csv")
>>> r.trials.groupby(["name", "method", "alpha"])["deploy_success"].mean()

``trials`` has one row per finished trial with the columns of the compact export
(:data:`dio_bench.export.COLUMNS`: identity, training and deployment figures, provenance)
whether it was read from a store or from an export, so the same code works on both.
``episodes`` (one row per deployment episode) and ``curves`` (one row per training-curve
checkpoint) come from a store only; read from an export they are empty DataFrames with the
same columns. Failed trials are left out (they have no figures; ``Store.trials(status=
"failed")`` lists them with their errors).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dio_bench.errors import DioError

if TYPE_CHECKING:  # pandas is imported when results are read, not with dio_bench
    import pandas as pd

#: trial columns copied onto every episode and curve row, so they group without a merge
KEYS = ["trial_id", "name", "scenario", "method", "algo", "alpha", "beta", "seed", "budget"]
EPISODE_COLUMNS = KEYS + ["idx", "outcome", "length", "return"]
CURVE_COLUMNS = KEYS + ["frames", "success", "failure", "timeout", "return"]


@dataclass(frozen=True)
class Results:
    """A store's (or an export's) results; unpacks as ``trials, episodes = results(path)``."""

    trials: "pd.DataFrame"
    episodes: "pd.DataFrame"
    curves: "pd.DataFrame"
    source: Path

    def __iter__(self):
        return iter((self.trials, self.episodes))

    def __repr__(self) -> str:
        return (f"Results({self.source}: {len(self.trials)} trials, {len(self.episodes)} "
                f"episodes, {len(self.curves)} curve points)")


def results(path: str | Path) -> Results:
    """The results at ``path``: a SQLite store (``.sqlite``, ``.db``) or an export (``.csv``).

    A path that is neither, or does not exist, raises a one-line :class:`DioError`.
    """
    import pandas as pd

    from dio_bench import export

    path = Path(path)
    if not path.exists():
        raise DioError(f"no results at {path}")
    if path.suffix.lower() == ".csv":
        trials = export.read(path)
        return Results(trials, pd.DataFrame(columns=EPISODE_COLUMNS),
                       pd.DataFrame(columns=CURVE_COLUMNS), path)
    from dio_bench.store import Store

    store = Store(path, create=False)
    try:
        rows = store.trials(status="done")
        trials = export.frame(export.export_row(r) for r in rows.to_dict("records"))
        episodes = _episodes(store.episodes(list(rows["trial_id"])), trials)
        curves = _curves(rows, trials)
    finally:
        store.close()
    return Results(trials, episodes, curves, path)


def _keys(trials: "pd.DataFrame") -> "pd.DataFrame":
    return trials[KEYS] if len(trials) else trials.reindex(columns=KEYS)


def _episodes(raw: "pd.DataFrame", trials: "pd.DataFrame") -> "pd.DataFrame":
    import pandas as pd

    raw = raw.rename(columns={"ret": "return"})
    metrics = pd.DataFrame(list(raw["metrics"]), index=raw.index) if len(raw) else None
    base = raw.drop(columns=["metrics"])
    if metrics is not None and len(metrics.columns):
        base = pd.concat([base, metrics], axis=1)
    out = _keys(trials).merge(base, on="trial_id", how="inner")
    extra = [c for c in out.columns if c not in EPISODE_COLUMNS]
    return out.reindex(columns=EPISODE_COLUMNS + extra).reset_index(drop=True)


def _curves(rows: "pd.DataFrame", trials: "pd.DataFrame") -> "pd.DataFrame":
    import pandas as pd

    points = [{"trial_id": r["trial_id"], **point} for r in rows.to_dict("records")
              for point in (r["curves"] or [])]
    raw = pd.DataFrame(points, columns=["trial_id", "frames", "success", "failure", "timeout",
                                        "return"])
    out = _keys(trials).merge(raw, on="trial_id", how="inner")
    return out.reindex(columns=CURVE_COLUMNS).reset_index(drop=True)


def seed_overlap(trials: "pd.DataFrame", min_seeds: int = 10, far: int = 5) -> dict[str, float]:
    """Whether neighbouring seeds' outcomes look alike (``docs/reproducibility.md``).

    Env copy i of trial seed k is seeded ``k + i``, the seed of copy i−1 of seed k+1, so
    neighbouring seeds share most of their environment streams. Per arm (one setting,
    learner, method and weight) with at least ``min_seeds`` seeds, every pair of seeds' absolute
    difference in a metric, in units of that arm's standard deviation over seeds, averaged
    over the pairs that are neighbours (k, k+1) and over those at least ``far`` apart. If the
    shared streams made outcomes alike, neighbours would differ by less.
    """
    import itertools

    import numpy as np

    arm = ["name", "algo", "hyperparams", "method", "rules", "alpha", "tau"]
    out: dict[str, float] = {"arms": 0.0}
    sums: dict[str, list[float]] = {}
    for _, g in trials.groupby(arm, dropna=False):
        if g["seed"].nunique() < min_seeds:
            continue
        out["arms"] += 1
        for metric in ("deploy_success", "train_failure"):
            by_seed = g.groupby("seed")[metric].mean()
            sd = float(by_seed.std(ddof=1))
            if not sd > 0:
                continue
            for (k, x), (j, y) in itertools.combinations(by_seed.items(), 2):
                gap = abs(int(j) - int(k))
                kind = "neighbours" if gap == 1 else "far" if gap >= far else None
                if kind:
                    sums.setdefault(f"{metric} {kind}", []).append(abs(x - y) / sd)
    out.update({k: float(np.mean(v)) for k, v in sorted(sums.items())})
    return out
