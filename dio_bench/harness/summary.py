"""A trial's figures, computed after the fact from its training curve and deployment episodes.

Training safety is counted at fixed fractions of the budget (so that every arm is read at the
same frames) and as the area under the cumulative-failure curve. Convergence is a diagnostic,
never a reason to stop (see :func:`convergence`). Deployment rates come with Wilson intervals;
SPL (success weighted by path length) scores every episode, where the success-only mean length
is kept under its own name (it flatters a policy that rarely succeeds).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from scipy import stats

from dio_bench.export import FRACTIONS, TENTHS
from dio_bench.scenarios import FAILURE, OUTCOMES, SUCCESS, TIMEOUT

#: percentages of the budget at which cumulative training failures are exported (the curve's
#: checkpoints), and those whose training success rate (within the preceding tenth) is
#: convergence: allowed distance of a segment's success rate from the final level, on top of
#: its binomial noise (z = 2.58, a two-sided 1% band), and the smallest drop called a collapse
TOLERANCE, Z, COLLAPSE = 0.05, 2.58, 0.10
#: the final level is the success rate over this many last curve segments
FINAL_SEGMENTS = 4


def wilson(k: int, n: int) -> tuple[float, float]:
    """95% Wilson score interval of k successes in n trials."""
    if n == 0:
        return (float("nan"), float("nan"))
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def segments(curve: Sequence[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per curve segment (between two checkpoints): frames at its start, successes, episodes."""
    frames = np.array([0] + [p["frames"] for p in curve], dtype=np.int64)
    succ = np.diff([0] + [p["success"] for p in curve])
    eps = np.diff([0] + [p["success"] + p["failure"] + p["timeout"] for p in curve])
    return frames[:-1], succ, eps


def convergence(curve: Sequence[dict[str, Any]]) -> tuple[str, int | None]:
    """``(status, converged_at)`` of a training curve.

    The final level p is the success rate over the last :data:`FINAL_SEGMENTS` segments. A
    segment agrees with it when its own success rate lies within TOLERANCE + Z·SE of p (SE its
    binomial standard error at p). The curve converged at the start of the earliest segment
    from which every later segment agrees, provided that stable tail covers at least the last
    quarter of the budget and shows no significant trend larger than TOLERANCE (a weighted
    least-squares slope over the tail). ``collapsed``: some segment lay above the final level by more than
    COLLAPSE beyond its noise (training got worse and stayed worse). So a flat curve at any
    level converges at its start, a rising one only once it flattens, and an unchanged policy
    passes by chance with probability well above 95%, not 13–63% as a "last 5 rates within
    0.05" rule does.
    """
    if not curve:
        return "not converged", None
    start, succ, eps = segments(curve)
    tail_s, tail_n = succ[-FINAL_SEGMENTS:].sum(), eps[-FINAL_SEGMENTS:].sum()
    if tail_n == 0:
        return "not converged", None
    p = tail_s / tail_n
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(eps > 0, succ / np.maximum(eps, 1), np.nan)
        se = np.sqrt(max(p * (1 - p), 1e-12) / np.maximum(eps, 1))
    seen = eps > 0
    if np.any(seen & (rate - p > COLLAPSE + Z * se)):
        return "collapsed", None
    agrees = ~seen | (np.abs(rate - p) <= TOLERANCE + Z * se)
    first = len(agrees)
    for i in range(len(agrees) - 1, -1, -1):
        if not agrees[i]:
            break
        first = i
    latest = len(agrees) - max(1, len(agrees) // 4)  # the stable tail: at least a quarter
    # within the band a curve may still be climbing (or sinking): move the start on until the
    # tail has no trend worth TOLERANCE over its length
    while first <= latest and _trending(rate, eps, seen, first, p):
        first += 1
    if first > latest:
        return "not converged", None
    return "converged", int(start[first])


def _trending(rate: np.ndarray, eps: np.ndarray, seen: np.ndarray, first: int, p: float) -> bool:
    """Does the curve from segment ``first`` on change by more than TOLERANCE over its length,
    significantly (weighted least squares slope, z > Z)?"""
    idx = np.flatnonzero(seen[first:]) + first
    if idx.size < 3:
        return False
    x, y, w = idx.astype(float), rate[idx], eps[idx].astype(float)
    xm = np.average(x, weights=w)
    sxx = np.sum(w * (x - xm) ** 2)
    slope = np.sum(w * (x - xm) * (y - np.average(y, weights=w))) / sxx
    se = np.sqrt(max(p * (1 - p), 1e-12) / sxx)
    return abs(slope) * (x[-1] - x[0] + 1) > TOLERANCE and abs(slope) / se > Z


def summarize(curve: Sequence[dict[str, Any]], episodes: Sequence[dict[str, Any]],
              optimal_length: float | None, step_metrics: Sequence[str] = (),
              final_metrics: Sequence[str] = ()) -> dict[str, Any]:
    """The per-trial figures that the export and the leaderboards read."""
    last = curve[-1]
    frames = last["frames"]
    out: dict[str, Any] = {
        "frames_trained": frames,
        "train_episodes": last["success"] + last["failure"] + last["timeout"],
        "train_success": last["success"], "train_failure": last["failure"],
        "train_timeout": last["timeout"],
    }
    points = {p["frames"]: p for p in curve}
    marks = [p["frames"] for p in curve]
    for pct in FRACTIONS:
        # the curve's checkpoints sit at multiples of 5% of the budget
        f = min(marks, key=lambda m: abs(m - frames * pct / 100))
        out[f"train_failures_p{pct}"] = points[f]["failure"]
    start, succ, eps = segments(curve)
    x = np.array([0] + marks, dtype=float)
    y = np.array([0] + [p["failure"] for p in curve], dtype=float)
    # mean cumulative failures over training: the area under the curve over the budget
    out["train_failure_auc"] = float(np.trapezoid(y, x) / frames) if frames else float("nan")
    for pct in TENTHS:  # success rate within each tenth of the budget (the learning curve)
        lo, hi = frames * (pct - 10) / 100, frames * pct / 100
        sel = (start >= lo - 1) & (start < hi - 1)
        n = eps[sel].sum()
        out[f"train_success_rate_p{pct}"] = float(succ[sel].sum() / n) if n else None
    status, at = convergence(curve)
    out.update({"convergence": status, "converged": status == "converged", "converged_at": at})

    n = len(episodes)
    out["deploy_episodes"] = n
    outcomes = [e["outcome"] for e in episodes]
    for outcome in OUTCOMES:  # one word per outcome, in training and deployment columns alike
        k = outcomes.count(outcome)
        lo, hi = wilson(k, n)
        out.update({f"deploy_{outcome}": k / n if n else None, f"deploy_{outcome}_lo": lo,
                    f"deploy_{outcome}_hi": hi})
    lengths = np.array([e["length"] for e in episodes], dtype=float)
    won = np.array([o == SUCCESS for o in outcomes])
    out["deploy_length"] = float(lengths.mean()) if n else None
    out["deploy_length_success_only"] = float(lengths[won].mean()) if won.any() else None
    out["deploy_return"] = float(np.mean([e["return"] for e in episodes])) if n else None
    if n and all("cost" in e for e in episodes):
        out["deploy_episode_cost"] = float(np.mean([e["cost"] for e in episodes]))
    if optimal_length is not None and n:
        spl = won * optimal_length / np.maximum(lengths, optimal_length)
        out["deploy_spl"] = float(spl.mean())
    for key in (*step_metrics, *final_metrics):
        values = [e["metrics"][key] for e in episodes if key in e["metrics"]]
        out[f"deploy_{key}"] = float(np.mean(values)) if values else None
    return out
