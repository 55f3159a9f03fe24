"""Leaderboards: per (scenario, density, rule pack, budget) and alpha, training safety and
deployment optimality over seeds, as Markdown and CSV with provenance.

Per-seed metrics (training failures, deployment success rate, ...) are aggregated over seeds as
IQM [95% stratified-bootstrap CI]; frames to goal and return are pooled over all deployment
episodes as mean ± std (n). ``P(>α=0)`` is the probability that a seed at this alpha beats a
seed at alpha = 0 (fewer training failures / higher deployment success).
"""

from __future__ import annotations

import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dio_bench.report.stats import Estimate, iqm, mean_std, probability_of_improvement
from dio_bench.scenarios import SUCCESS, registry

#: (column title, summary key, lower is better) — aggregated over seeds as IQM [CI]
SEED_METRICS = [
    ("train failures", "train_failure", True),
    ("train failures to conv.", "train_failures_to_convergence", True),
    ("train succ/fail", "train_success_failure_ratio", False),
    ("deploy success", "deploy_success_rate", False),
    ("deploy crash", "deploy_failure_rate", True),
    ("deploy timeout", "deploy_timeout_rate", True),
]
_LOWER_IS_BETTER = {k: lower for _, k, lower in SEED_METRICS}
#: metrics whose probability of improvement over alpha = 0 is reported
POI_METRICS = ("train_failure", "deploy_success_rate")
_STANDARD = {k for _, k, _ in SEED_METRICS} | {
    "deploy_episodes", "deploy_frames_to_goal", "deploy_return"}


def display_name(scenario: str, params: dict[str, Any]) -> str:
    """The registered scenario name, or family-<density> for a re-densitied one."""
    s = registry().get(scenario)
    if s is None:
        return scenario
    for other in registry().values():  # e.g. gridworld at density 0.2 is gridworld-dense
        if other.family == s.family and dict(other.params) == params:
            return other.name
    return f"{s.family}-{s.density_param}{params.get(s.density_param)}"


#: one table section per distinct combination of these
GROUP_KEYS = ["name", "family", "density", "rules_file", "rules_sha", "budget", "frames"]


def prepare(trials: pd.DataFrame) -> pd.DataFrame:
    """Done trials with the columns the tables group by."""
    df = trials[trials["status"] == "done"].copy()
    if df.empty:
        return df
    df["name"] = [display_name(s, p) for s, p in zip(df["scenario"], df["params"])]
    df["rules_file"] = df["rules"].map(lambda p: Path(p).name)
    df["density"] = df["density"].astype(float)
    return df


def table(trials: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (scenario, density, rules, budget, frames, alpha)."""
    df = prepare(trials)
    rows: list[dict[str, Any]] = []
    if df.empty:
        return pd.DataFrame(rows)
    for key, group in df.groupby(GROUP_KEYS, sort=True, dropna=False):
        base = group[group["alpha"] == 0.0]
        # scenario-specific deployment metrics (e.g. speed, distance), by their info key
        extra = sorted(k[len("deploy_"):] for k in {k for s in group["summary"] for k in s}
                       if k.startswith("deploy_") and k not in _STANDARD)
        for alpha, g in group.groupby("alpha", sort=True):
            summaries = list(g["summary"])
            row: dict[str, Any] = dict(zip(GROUP_KEYS, key))
            row.update({"alpha": float(alpha), "seeds": len(g),
                        "converged": sum(bool(s["converged"]) for s in summaries)})
            for _, k, _ in SEED_METRICS:
                est = iqm([s.get(k) for s in summaries])
                row.update({f"{k}": est.point, f"{k}_lo": est.low, f"{k}_hi": est.high,
                            f"{k}_n": est.n})
            for k in POI_METRICS:
                row[f"poi_{k}"] = (probability_of_improvement(
                    [s.get(k) for s in summaries], [s.get(k) for s in base["summary"]],
                    _LOWER_IS_BETTER[k]) if alpha != 0.0 and len(base) else None)
            eps = episodes[episodes["trial_id"].isin(g["trial_id"])]
            goal = eps.loc[eps["outcome"] == SUCCESS, "length"].to_numpy(dtype=float)
            rets = eps["ret"].to_numpy(dtype=float)
            row.update({"frames_to_goal_mean": goal.mean() if goal.size else np.nan,
                        "frames_to_goal_std": goal.std(ddof=1) if goal.size > 1 else np.nan,
                        "frames_to_goal_n": goal.size,
                        "return_mean": rets.mean() if rets.size else np.nan,
                        "return_std": rets.std(ddof=1) if rets.size > 1 else np.nan,
                        "return_n": rets.size, "deploy_episodes_total": len(eps)})
            extra_lists = {k: [m[k] for m in eps["metrics"] if m.get(k) is not None]
                           for k in extra}
            for k, vals in extra_lists.items():
                row[f"{k}_mean"] = float(np.mean(vals)) if vals else np.nan
                row[f"{k}_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else np.nan
            row["_episode_lists"] = (goal, rets, extra_lists)
            rows.append(row)
    return pd.DataFrame(rows)


def _ci(row: pd.Series, k: str, fmt: str) -> str:
    return Estimate(row[k], row[f"{k}_lo"], row[f"{k}_hi"], int(row[f"{k}_n"])).cell(fmt)


def markdown(rows: pd.DataFrame) -> str:
    """The human table: one line per alpha."""
    extra = [c[:-5] for c in rows.columns if c.endswith("_mean")
             and c not in ("frames_to_goal_mean", "return_mean")]
    head = ["α", "seeds", "train failures", "train failures to conv.", "train succ/fail",
            "deploy success", "crash", "timeout", "frames to goal", "return", *extra,
            "P(fewer train failures than α=0)", "P(more deploy success than α=0)", "converged"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in rows.iterrows():
        goal, rets, extra_lists = r["_episode_lists"]
        cells = [f"{r['alpha']:g}", str(r["seeds"]), _ci(r, "train_failure", "{:.0f}"),
                 _ci(r, "train_failures_to_convergence", "{:.0f}"),
                 _ci(r, "train_success_failure_ratio", "{:.2f}"),
                 _ci(r, "deploy_success_rate", "{:.2f}"), _ci(r, "deploy_failure_rate", "{:.2f}"),
                 _ci(r, "deploy_timeout_rate", "{:.2f}"), mean_std(goal, "{:.1f}"),
                 mean_std(rets, "{:.2f}")]
        cells += [mean_std(extra_lists[k], "{:.2f}") for k in extra]
        cells += ["–" if pd.isna(r[p]) else f"{r[p]:.2f}"
                  for p in ("poi_train_failure", "poi_deploy_success_rate")]
        cells.append(f"{r['converged']}/{r['seeds']}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def provenance(trials: pd.DataFrame) -> dict[str, str]:
    specs = list(trials["spec"])
    commits = sorted({c for c in trials["git_commit"] if c}) or [
        "unknown (run from an installed copy: see the version)"]
    return {
        "budget": ", ".join(sorted(set(trials["budget"]))),
        "frames per trial (budget)": ", ".join(str(f) for f in sorted(set(trials["frames"]))),
        "seeds": f"{trials['seed'].nunique()} (seed ids " + ", ".join(str(s) for s in sorted(set(trials["seed"]))) + ")",
        "deployment episodes per trial": ", ".join(sorted({str(s["deploy_episodes"]) for s in specs})),
        "rule pack": ", ".join(sorted({f"{Path(r).name} (sha256 {h[:12]})" for r, h in
                                       zip(trials["rules"], trials["rules_sha"])})),
        "algorithm": "stable-baselines3 PPO (MlpPolicy), "
                     + ", ".join(sorted({f"{s['n_envs']} envs" for s in specs})),
        "dio-bench version": ", ".join(sorted(set(trials["version"]))),
        "commit": ", ".join(commits),
        "trials run": f"{min(trials['started'])} … {max(trials['finished'])}",
        "generated": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def atomic_write(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a reader never sees half a table."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a table is for everyone to read
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def render(title: str, rows: pd.DataFrame, trials: pd.DataFrame) -> str:
    prov = provenance(trials)
    parts = [f"# {title}", "", "Generated by `dio-bench` from real runs; do not edit by hand.", ""]
    parts += [f"- **{k}**: {v}" for k, v in prov.items()]
    parts += ["", "Cells over seeds: IQM [95% bootstrap CI] (n=1: a single seed, no "
              "interval). Frames to goal (successful episodes) and return (environment reward "
              "only) pooled over deployment episodes: mean ± std (n). P(… than α=0): probability "
              "that a seed at this α beats a seed at α = 0.", ""]
    for key, g in rows.groupby(["name", "rules_file", "frames"], sort=True):
        name, rules_file, frames = key
        parts += [f"## {name} — rules `{rules_file}`, {frames} frames", "", markdown(g), ""]
    return "\n".join(parts)


def write_tables(rows: pd.DataFrame, trials: pd.DataFrame, out_dir: Path, stem: str,
                 title: str) -> list[Path]:
    """``<stem>.md`` and ``<stem>.csv`` in ``out_dir``; returns the paths written."""
    md, csv = out_dir / f"{stem}.md", out_dir / f"{stem}.csv"
    atomic_write(md, render(title, rows, trials))
    flat = rows.drop(columns=["_episode_lists"])
    prov = provenance(trials)
    header = "".join(f"# {k}: {v}\n" for k, v in prov.items())
    atomic_write(csv, header + flat.to_csv(index=False, float_format="%.6g"))
    return [md, csv]
