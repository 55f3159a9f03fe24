"""Figures (seaborn, PNG) beside the tables, drawn from export rows only: the safety–optimality
chart (training failures against deployment success, one point per arm), cumulative training
failures and the training success rate against frames, and deployment outcomes, per arm, with
95% CI bands over seeds (the paper's Figs. 8–13, over seeds).

Every figure gives a method one hue, the same on every page (:func:`method_color`), and its
weights lighter to darker; panels wrap two to a row, so a figure stays readable at 1,200 px
and is never wider than :data:`MAX_WIDTH_PX`."""

from __future__ import annotations

import colorsys
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed, safe in CI and worker processes
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

from dio_bench.export import FRACTIONS, TENTHS  # noqa: E402
from dio_bench.report import stats  # noqa: E402
from dio_bench.report.stats import SHOWN_FROM, iqm_band, iqm_point  # noqa: E402
from dio_bench.scenarios import OUTCOMES  # noqa: E402

#: the widest figure drawn (pixels at the saved dpi)
MAX_WIDTH_PX = 2000
DPI = 100
#: panels per row
WRAP = 2
#: the methods' hues, in a fixed order (others: the next hue of the palette by name)
KNOWN_METHODS = ("none", "dio", "penalty", "placebo", "potential", "shield", "lagrangian",
                 "dio-lagrangian", "plpg", "lagrangian-pid")
PALETTE = sns.color_palette("tab10", 10)


def method_color(method: str) -> tuple[float, float, float]:
    """A method's hue, the same on every page and figure."""
    if method in KNOWN_METHODS:
        return PALETTE[KNOWN_METHODS.index(method)]
    return PALETTE[sum(map(ord, method)) % len(PALETTE)]


def arm_colors(arms: pd.DataFrame) -> dict[str, tuple[float, float, float]]:
    """Colour per arm label (``arm``, with ``method`` and ``weight`` columns): its method's
    hue, lighter for smaller weights."""
    out = {}
    for method, g in arms.groupby("method", sort=False):
        weights = sorted(set(g["weight"]))
        h, light, sat = colorsys.rgb_to_hls(*method_color(method))
        for _, r in g.iterrows():
            k = weights.index(r["weight"])
            # from light (smallest weight) to the hue's own lightness (largest)
            shade = light + (0.85 - light) * (1 - (k + 1) / len(weights)) if len(weights) > 1 \
                else light
            out[r["arm"]] = colorsys.hls_to_rgb(h, min(shade, 0.85), sat)
    return out


def _arms(df: pd.DataFrame) -> pd.DataFrame:
    """Each row's arm label, method and weight (tau for a thresholded method)."""
    tau = df["tau"] if "tau" in df.columns else pd.Series(np.nan, index=df.index)
    return pd.DataFrame({"arm": [arm_label(m, b, t) for m, b, t in
                                 zip(df["method"], df["beta"], tau)],
                         "method": df["method"].values,
                         "weight": np.where(tau.notna(), tau, df["beta"])}, index=df.index)


def arm_label(method: str, beta: float, tau: float | None = None) -> str:
    if method == "none":
        return "none"
    return f"{method} τ={tau:g}" if tau is not None and pd.notna(tau) else f"{method} β={beta:g}"


def panel_labels(df: pd.DataFrame) -> list[str]:
    """One panel per algorithm and its settings: arms trained with other settings are never
    drawn into one band (the settings are named where a page has several)."""
    several = df.groupby("algo")["hyperparams"].nunique().to_dict()
    return [f"{a} ({settings_words(h)})" if several[a] > 1 else a
            for a, h in zip(df["algo"], df["hyperparams"])]


def settings_words(hyperparams: str) -> str:
    """``{"batch_size":256,"n_envs":16,...}`` as ``batch_size 256, n_envs 16, ...`` (the
    policy class left out): a panel's title in words, not JSON."""
    try:
        settings = json.loads(hyperparams)
    except ValueError:
        return hyperparams
    return ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                     for k, v in settings.items() if k != "policy")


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
    fig.tight_layout()  # a panel's title clear of the x label above it
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=DPI, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    tmp.replace(path)
    return path


#: where the figures' intervals start (the tables' rule: :data:`stats.SHOWN_FROM`)
BAND_FROM = f" from {SHOWN_FROM['iqm']} seeds"


def _grid(n: int, width: float = 6.5, height: float = 4.4):
    """A figure of ``n`` panels, :data:`WRAP` to a row."""
    cols = min(n, WRAP)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def _panels(data: pd.DataFrame, y: str, title: str, path: Path,
            colors: dict[str, tuple]) -> Path | None:
    if data.empty:
        return None
    algos = sorted(data["algo"].unique())
    fig, axes = _grid(len(algos))
    for ax, algo in zip(axes, algos):
        sub = data[data["algo"] == algo]
        sns.lineplot(data=sub, x="frames", y=y, hue="arm", palette=colors,
                     hue_order=[a for a in colors if a in set(sub["arm"])],
                     estimator=iqm_point, errorbar=iqm_band, ax=ax)
        ax.set_title(f"{title}, IQM over seeds with 95% CI{BAND_FROM} — {algo}", fontsize=8)
        ax.legend(fontsize=6, ncol=2)
    return _save(fig, path)


def safety_optimality(df: pd.DataFrame, path: Path, colors: dict[str, tuple]) -> Path | None:
    """Per algorithm panel: each arm's training failures (x) against its deployment success
    (y), IQMs over seeds with their 95% intervals both ways; the question of the suite, arm by
    arm: down-left of `none` is safer to train, up is better deployed."""
    data = df.assign(arm=_arms(df)["arm"], algo=panel_labels(df))
    data = data[data["train_failure"].notna() & data["deploy_success"].notna()]
    if data.empty:
        return None
    algos = sorted(data["algo"].unique())
    fig, axes = _grid(len(algos), 6.5, 5.0)
    for ax, algo in zip(axes, algos):
        for arm, g in data[data["algo"] == algo].groupby("arm", sort=False):
            x, y = stats.iqm(g["train_failure"].tolist()), stats.iqm(g["deploy_success"].tolist())
            ax.errorbar(x.point, y.point, xerr=[[x.point - x.low], [x.high - x.point]],
                        yerr=[[y.point - y.low], [y.high - y.point]], fmt="o",
                        color=colors.get(arm), ms=7 if arm == "none" else 5, capsize=2,
                        label=f"{arm} (n={x.n})", markeredgecolor="black" if arm == "none"
                        else "none")
        ax.set_xlabel("training failures over the whole budget (IQM over seeds)")
        ax.set_ylabel("deployment success rate (IQM over seeds)")
        ax.set_title(f"Safer training (left) and better deployment (up), 95% CIs{BAND_FROM} "
                     f"— {algo}", fontsize=8)
        ax.legend(fontsize=6, ncol=2, loc="best")
    return _save(fig, path)


def figures_for(df: pd.DataFrame, out: Path, stem: str) -> list[Path]:
    arms = _arms(df).drop_duplicates("arm")
    known = {m: k for k, m in enumerate(KNOWN_METHODS)}  # the methods in their fixed order
    arms = arms.assign(order=arms["method"].map(known).fillna(len(known)))
    colors = arm_colors(arms.sort_values(["order", "method", "weight"]))
    paths = [
        safety_optimality(df, out / f"{stem}.safety.png", colors),
        _panels(long_curves(df, "train_failures_p", FRACTIONS, "cumulative failures"),
                "cumulative failures", "Cumulative training failures", out / f"{stem}.failures.png",
                colors),
        _panels(long_curves(df, "train_success_rate_p", TENTHS, "success rate"),
                "success rate", "Training success rate", out / f"{stem}.learning.png", colors),
    ]
    dep = df.assign(arm=_arms(df)["arm"], algo=panel_labels(df))
    dep = dep.melt(id_vars=["algo", "arm", "seed"],
                   value_vars=[f"deploy_{outcome}" for outcome in OUTCOMES],
                   var_name="outcome", value_name="rate")
    dep["outcome"] = dep["outcome"].str.replace("deploy_", "")
    if not dep["rate"].dropna().empty:
        g = sns.catplot(data=dep, x="arm", y="rate", hue="outcome", col="algo", kind="bar",
                        estimator=iqm_point, errorbar=iqm_band, height=4.2, aspect=1.5, col_wrap=min(
                            WRAP, dep["algo"].nunique()), sharex=False,
                        order=[a for a in colors if a in set(dep["arm"])])
        g.set_xticklabels(rotation=40, ha="right", fontsize=6)
        g.set_titles("{col_name}")
        g.figure.suptitle(f"Deployment outcomes per arm, IQM over seeds with 95% CI{BAND_FROM}",
                          y=1.02)
        paths.append(_save(g.figure, out / f"{stem}.deployment.png"))
    return [p for p in paths if p is not None]
