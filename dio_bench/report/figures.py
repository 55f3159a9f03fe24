"""Figures (seaborn, PNG) next to the tables: the paper's Figs. 8–13 over seeds, with CI bands."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed, safe in CI and worker processes
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402


def curves_frame(trials: pd.DataFrame) -> pd.DataFrame:
    """Long table of training curves: one row per (trial, checkpoint), each (scenario, alpha)
    cut at the frames its earliest-stopping seed reached, so a band never mixes seeds that
    were still training with seeds that had stopped at convergence."""
    rows = []
    for _, t in trials.iterrows():
        for p in t["curves"] or []:
            rows.append({"scenario": t["name"], "density": t["density"], "alpha": f"{t['alpha']:g}",
                         "seed": t["seed"], "frames": p["frames"], "cumulative failures": p["failure"],
                         "training return": p["return"], "success rate (last 100 episodes)":
                         p["success_rate"]})
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    last = df.groupby(["scenario", "alpha", "seed"])["frames"].max().groupby(["scenario", "alpha"]).min()
    return df[df["frames"] <= last.loc[list(zip(df["scenario"], df["alpha"]))].to_numpy()]


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def training_curves(trials: pd.DataFrame, out: Path, stem: str) -> list[Path]:
    """Cumulative failures, return and success rate against frames, per alpha (95% CI bands)."""
    df = curves_frame(trials)
    if df.empty:
        return []
    paths = []
    for metric, tag in (("cumulative failures", "failures"), ("training return", "return"),
                        ("success rate (last 100 episodes)", "sample-efficiency")):
        scen = sorted(df["scenario"].unique())
        fig, axes = plt.subplots(1, len(scen), figsize=(5 * len(scen), 3.6), squeeze=False)
        for ax, name in zip(axes[0], scen):
            sns.lineplot(data=df[df["scenario"] == name].dropna(subset=[metric]), x="frames",
                         y=metric, hue="alpha", palette="colorblind", errorbar=("ci", 95),
                         n_boot=500, seed=0, ax=ax)
            ax.set_title(f"{name} (mean over seeds, 95% CI)")
        paths.append(_save(fig, out / f"{stem}.{tag}.png"))
    return paths


def overall_failures(trials: pd.DataFrame, episodes: pd.DataFrame, out: Path, stem: str) -> list[Path]:
    """Failures during training and deployment per alpha and density (the paper's Figs. 12–13)."""
    train = pd.DataFrame({"density": trials["density"], "alpha": trials["alpha"].map("{:g}".format),
                          "failures": [s["train_failure"] for s in trials["summary"]]})
    ep = episodes.merge(trials[["trial_id", "density", "alpha"]], on="trial_id")
    ep["alpha"] = ep["alpha"].map("{:g}".format)
    deploy = (ep.assign(failure=ep["outcome"] == "failure")
              .groupby(["trial_id", "density", "alpha"], as_index=False)["failure"].mean())
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    sns.barplot(data=train, x="alpha", y="failures", hue="density", errorbar=("ci", 95),
                n_boot=500, seed=0, ax=axes[0])
    axes[0].set_title("failures during training (mean, 95% CI over seeds)")
    if not deploy.empty:
        sns.barplot(data=deploy, x="alpha", y="failure", hue="density", errorbar=("ci", 95),
                    n_boot=500, seed=0, ax=axes[1])
    axes[1].set_title("crash rate during deployment (mean, 95% CI)")
    return [_save(fig, out / f"{stem}.overall-failures.png")]
