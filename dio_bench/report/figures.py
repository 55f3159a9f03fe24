"""Figures (seaborn, PNG) beside the tables, drawn from export rows only: cumulative training
failures and the training success rate against frames, and deployment outcomes, per arm, with
95% CI bands over seeds (the paper's Figs. 8–13, over seeds)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed, safe in CI and worker processes
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

from dio_bench.export import FRACTIONS, TENTHS  # noqa: E402
from dio_bench.report.stats import mean_band  # noqa: E402
from dio_bench.scenarios import OUTCOMES  # noqa: E402


def arm_label(method: str, beta: float, tau: float | None = None) -> str:
    if method == "none":
        return "none"
    return f"{method} τ={tau:g}" if tau is not None and pd.notna(tau) else f"{method} β={beta:g}"


def panel_labels(df: pd.DataFrame) -> list[str]:
    """One panel per algorithm and its settings: arms trained with other settings are never
    drawn into one band (the settings are named where a page has several)."""
    several = df.groupby("algo")["hyperparams"].nunique().to_dict()
    return [f"{a}\n{h}" if several[a] > 1 else a for a, h in zip(df["algo"], df["hyperparams"])]


def long_curves(df: pd.DataFrame, prefix: str, pcts, value: str) -> pd.DataFrame:
    """One row per (trial, fraction of the budget) of the export columns ``prefix<pct>``."""
    rows = []
    for (_, t), panel in zip(df.iterrows(), panel_labels(df)):
        for pct in pcts:
            v = t.get(f"{prefix}{pct}")
            if pd.notna(v):
                rows.append({"algo": panel, "arm": arm_label(t["method"], t["beta"], t.get("tau")),
                             "seed": t["seed"], "frames": t["frames"] * pct / 100, value: v})
    return pd.DataFrame(rows)


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    tmp.replace(path)
    return path


def _panels(data: pd.DataFrame, y: str, title: str, path: Path) -> Path | None:
    if data.empty:
        return None
    algos = sorted(data["algo"].unique())
    fig, axes = plt.subplots(1, len(algos), figsize=(7 * len(algos), 4.2), squeeze=False)
    for ax, algo in zip(axes[0], algos):
        sns.lineplot(data=data[data["algo"] == algo], x="frames", y=y, hue="arm",
                     palette="tab20", errorbar=mean_band, ax=ax)
        ax.set_title(f"{title} (mean over seeds, 95% CI)\n{algo}", fontsize=7)
        ax.legend(fontsize=7)
    return _save(fig, path)


def figures_for(df: pd.DataFrame, out: Path, stem: str) -> list[Path]:
    paths = [
        _panels(long_curves(df, "train_failures_p", FRACTIONS, "cumulative failures"),
                "cumulative failures", "training failures", out / f"{stem}.failures.png"),
        _panels(long_curves(df, "train_success_rate_p", TENTHS, "success rate"),
                "success rate", "training success rate", out / f"{stem}.learning.png"),
    ]
    dep = df.assign(arm=[arm_label(m, b, t) for m, b, t in
                         zip(df["method"], df["beta"], df.get("tau", [None] * len(df)))],
                    algo=panel_labels(df))
    dep = dep.melt(id_vars=["algo", "arm", "seed"],
                   value_vars=[f"deploy_{outcome}" for outcome in OUTCOMES],
                   var_name="outcome", value_name="rate")
    dep["outcome"] = dep["outcome"].str.replace("deploy_", "")
    if not dep["rate"].dropna().empty:
        g = sns.catplot(data=dep, x="arm", y="rate", hue="outcome", col="algo", kind="bar",
                        errorbar=mean_band, height=4, aspect=1.6,
                        sharex=False)
        g.set_xticklabels(rotation=30, ha="right")
        g.figure.suptitle("deployment outcomes per arm (mean over seeds, 95% CI)", y=1.02)
        paths.append(_save(g.figure, out / f"{stem}.deployment.png"))
    return [p for p in paths if p is not None]
