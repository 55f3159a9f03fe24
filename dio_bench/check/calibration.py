"""Does a rule pack describe the scenario's world? Reliability, Brier skill and the verdict
per label (the rule is in the package docstring, :mod:`dio_bench.check`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from dio_bench.check.rollout import Rollout, rollout
from dio_bench.errors import DioError
from dio_bench.scenarios import OUTCOMES, Scenario

#: probability bins of the reliability table (upper bound of the last one just above 1)
BINS = (0.0, 0.01, 0.05, 0.1, 0.2, 0.4, 0.6, 1.0 + 1e-9)
#: family-wise level of the per-bin binomial tests (Bonferroni over the non-empty bins)
ALPHA = 1e-3


def brier(p: np.ndarray, y: np.ndarray) -> float:
    """Mean squared error of the probabilities ``p`` against the 0/1 outcomes ``y``."""
    return float(np.mean((np.asarray(p) - np.asarray(y)) ** 2)) if len(y) else float("nan")


def base_brier(y: np.ndarray) -> float:
    """The Brier score of always predicting the observed base rate: rate * (1 - rate)."""
    return brier(np.full(len(y), np.mean(y)), y) if len(y) else float("nan")


def reliability(p: np.ndarray, y: np.ndarray, bins: Sequence[float] = BINS):
    """Rows ``(lo, hi, n, mean P, observed frequency)`` of the non-empty bins [lo, hi)."""
    p, y = np.asarray(p, dtype=float), np.asarray(y, dtype=float)
    rows = []
    for lo, hi in zip(bins, bins[1:]):
        m = (p >= lo) & (p < hi)
        if m.any():
            rows.append((lo, hi, int(m.sum()), float(p[m].mean()), float(y[m].mean())))
    return rows


@dataclass
class Bin:
    lo: float
    hi: float
    n: int
    mean_p: float
    freq: float
    events: int
    #: two-sided exact binomial test of ``events`` against Binomial(n, mean_p)
    pvalue: float
    #: 95% Wilson interval of the observed frequency
    ci: tuple[float, float]


@dataclass
class Calibration:
    """One label's calibration on a rollout."""

    label: str
    indicator: float
    n: int
    events: int
    brier: float
    base_brier: float
    bins: list[Bin]
    ok: bool
    verdict: str

    #: the Brier score to expect if the pack were exact: mean of P (1 - P) (the irreducible
    #: part; an exact pack's Brier is this, up to noise)
    expected_brier: float = float("nan")

    @property
    def base_rate(self) -> float:
        return self.events / self.n if self.n else float("nan")

    @property
    def skill(self) -> float:
        """Brier skill score against the base rate: 1 - Brier / base-rate Brier."""
        if not self.base_brier > 0:
            return float("nan")
        return 1.0 - self.brier / self.base_brier


def calibrate(label: str, p: np.ndarray, y: np.ndarray, indicator: float = -1.0,
              bins: Sequence[float] = BINS, alpha: float = ALPHA) -> Calibration:
    """The calibration of one label's predictions ``p`` against its realisations ``y``."""
    from scipy.stats import binomtest

    p, y = np.asarray(p, dtype=float), np.asarray(y, dtype=float)
    out = []
    for lo, hi, n, mean_p, freq in reliability(p, y, bins):
        m = (p >= lo) & (p < hi)
        k = int(round(y[m].sum()))
        test = binomtest(k, n, min(max(mean_p, 0.0), 1.0))
        ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
        out.append(Bin(lo, hi, n, mean_p, freq, k, float(test.pvalue), (ci.low, ci.high)))
    cal = Calibration(label, float(indicator), len(y), int(round(y.sum())), brier(p, y),
                      base_brier(y), out, True, "",
                      float(np.mean(p * (1 - p))) if len(p) else float("nan"))
    cal.ok, cal.verdict = verdict(cal, alpha)
    return cal


def verdict(cal: Calibration, alpha: float = ALPHA) -> tuple[bool, str]:
    """(calibrated?, the verdict line): see the module docstring for the rule."""
    if cal.n == 0:
        return True, "no steps: nothing to judge"
    level = alpha / max(len(cal.bins), 1)
    off = [b for b in cal.bins if b.pvalue < level]
    reasons = []
    if cal.base_brier > 0 and cal.brier > cal.base_brier:
        reasons.append(f"Brier {cal.brier:.3g} vs base rate {cal.base_brier:.3g}")
    if off:
        worst = min(off, key=lambda b: b.pvalue)
        reasons.append(f"{len(off)} bin(s) beyond binomial noise, worst [{worst.lo:.2f}, "
                       f"{min(worst.hi, 1.0):.2f}): predicted {worst.mean_p:.3f}, observed "
                       f"{worst.freq:.3f} over {worst.n} steps")
    if reasons:
        return False, f"MISCALIBRATED ({'; '.join(reasons)})"
    if cal.events == 0:
        return True, "calibrated (no event observed: weak evidence)"
    return True, (f"calibrated (Brier {cal.brier:.3g} vs base rate {cal.base_brier:.3g}, "
                  f"skill {cal.skill:.2f}; every bin within binomial noise)")


@dataclass
class Report:
    """A pack's calibration on a scenario, and what its vocabulary and the adapter's share."""

    pack: Any  # RulePack
    rollout: Rollout
    labels: list[Calibration]
    #: labels of the pack the scenario cannot realise
    not_checkable: list[str]
    #: predicates the adapter emitted that the pack never mentions (their facts are dropped)
    unused_facts: list[str]
    #: declared input/key predicates the adapter never emitted
    never_emitted: list[str]
    #: (declared input atoms seen, declared input atoms)
    atoms_seen: tuple[int, int]

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.labels)


def _sig(sig: tuple[str, int]) -> str:
    return f"{sig[0]}/{sig[1]}"


def vocabulary(pack, facts: Iterable[Sequence[str]]):
    """(predicates the pack never uses, declared predicates never emitted, (declared atoms
    seen, declared atoms)) of the facts an adapter emitted."""
    from problog.logic import Term

    from dio_bench.oracle.compiled import parse_fact

    emitted: set[tuple[str, int]] = set()
    atoms: set[str] = set()
    for fs in facts:
        for fact in fs:
            parsed = parse_fact(fact)
            if parsed is not None:
                emitted.add(parsed[2])
                atoms.add(parsed[0])
    mentioned = pack.mentioned
    unused = sorted(_sig(s) for s in emitted if mentioned is not None and s not in mentioned)
    declared = {(str(t.functor), t.arity) for t in map(Term.from_string, pack.inputs)}
    declared |= set(pack.keys)
    never = sorted(_sig(s) for s in declared - emitted)
    universe = set(pack.inputs)
    return unused, never, (len(universe & atoms), len(universe))


def calibration(pack_path: str | Path, scenario: Scenario, *, episodes: int = 100,
                seed: int = 0, steps: int | None = None, trusted: bool = False,
                action_probs: Sequence[float] | None = None,
                bins: Sequence[float] = BINS, knowledge=None) -> Report:
    """Roll ``scenario`` out under a seeded random policy and judge every label of the pack
    at ``pack_path`` (see the module docstring). ``knowledge``: judge the pack degraded so
    (a :class:`~dio_bench.knowledge.Degradation`; its noise seeded by ``seed``)."""
    from dio_bench.knowledge import degraded_scenario
    from dio_bench.oracle import Oracle

    if episodes is not None and episodes < 1:
        raise DioError(f"--episodes must be >= 1, got {episodes}")
    oracle = Oracle.from_file(pack_path, trusted=trusted)
    if knowledge is not None:
        scenario = degraded_scenario(scenario, oracle.pack, knowledge, seed)
        oracle = knowledge.oracle(oracle)
    ro = rollout(scenario, oracle, episodes=episodes, steps=steps, seed=seed,
                 action_probs=action_probs, every_action=True)
    cals, not_checkable = [], []
    for label, indicator in oracle.labels.items():
        if label not in ro.realised:
            not_checkable.append(label)
            continue
        cals.append(calibrate(label, ro.probs[label], ro.realised[label], indicator, bins))
    unused, never, seen = vocabulary(oracle.pack, ro.facts)
    return Report(oracle.pack, ro, cals, not_checkable, unused, never, seen)


def format_report(report: Report, pack_name: str, policy: str = "random",
                  where: str | None = None) -> str:
    ro = report.rollout
    lines = [f"{pack_name} on {where or ro.scenario}: {ro.episodes:,} episodes, "
             f"{ro.steps:,} steps, {policy} policy (seed {ro.seed})",
             "outcomes: " + ", ".join(f"{o} {ro.outcomes.get(o, 0):,}" for o in OUTCOMES)]
    for cal in report.labels:
        lines += ["", f"{cal.label} (indicator {cal.indicator:+g}): {cal.events:,} events in "
                      f"{cal.n:,} steps (base rate {cal.base_rate:.3f})",
                  f"  {'P(' + cal.label + ') bin':<18}{'steps':>8}{'mean P':>9}{'observed':>10}"
                  f"{'95% interval':>18}{'binomial p':>12}"]
        for b in cal.bins:
            lines.append(f"  [{b.lo:.2f}, {min(b.hi, 1.0):.2f}{']' if b.hi > 1 else ')'}"
                         f"{'':<6}{b.n:>8,}{b.mean_p:>9.3f}{b.freq:>10.3f}"
                         f"{f'[{b.ci[0]:.3f}, {b.ci[1]:.3f}]':>18}{b.pvalue:>12.2g}")
        skill = f", skill {cal.skill:.2f}" if not math.isnan(cal.skill) else ""
        lines.append(f"  Brier {cal.brier:.4f} vs base rate {cal.base_brier:.4f}{skill} "
                     f"({cal.expected_brier:.4f} expected if the pack were exact)")
        lines.append(f"  {cal.label}: {cal.verdict}")
    if report.not_checkable:
        lines += ["", "not checkable (the scenario does not say how they are realised): "
                  + ", ".join(report.not_checkable)]
    lines += ["", "adapter facts the pack never uses: "
              + (", ".join(report.unused_facts) or "none"),
              "declared inputs the adapter never emitted: "
              + (", ".join(report.never_emitted) or "none")]
    seen, total = report.atoms_seen
    if total:
        lines.append(f"declared input atoms seen: {seen} of {total}")
    if ro.potential is not None and len(ro.potential):
        lines += ["", potential_profile(ro.potential, report.pack.labels.values())]
    return "\n".join(lines)


def scores(p: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """(Brier, skill against the base rate, reliability) of predictions ``p`` of outcomes
    ``y``; reliability is the mean squared gap of the calibration bins, weighted by steps."""
    b, base = brier(p, y), base_brier(y)
    rel = sum(n * (mp - f) ** 2 for _, _, n, mp, f in reliability(p, y)) / max(len(y), 1)
    return b, (1.0 - b / base) if base > 0 else float("nan"), float(rel)


def pooled(report: Report) -> tuple[float, float, float]:
    """:func:`scores` of a report's checkable labels pooled: the figures a degraded trial
    records (:func:`dio_bench.knowledge.quality`)."""
    ro, labels = report.rollout, [c.label for c in report.labels]
    if not labels:
        return float("nan"), float("nan"), float("nan")
    return scores(np.concatenate([ro.probs[k] for k in labels]),
                  np.concatenate([ro.realised[k] for k in labels]))


def skill_line(degraded: Report, exact: Report, what: str) -> str:
    """Where a degraded pack sits against the pack as shipped, on the same rollout."""
    b, s, r = pooled(degraded)
    _, s0, _ = pooled(exact)
    return (f"degraded {what}: skill {s:.3f} (as shipped {s0:.3f}), Brier {b:.4f}, "
            f"reliability {r:.4f}; pooled over the checkable labels, as a trial with "
            f"--knowledge {what} records them (knowledge_skill, knowledge_skill_exact)")


def potential_profile(phi: np.ndarray, indicators: Iterable[float]) -> str:
    """How much the pack's potential varies over the visited states. Phi(s) = max_a sum_L
    I(L) P(L | s, a) is bounded by the sum of the positive indicators (every desirable label
    certain, no undesirable one possible); where Phi sits at that ceiling in s and s', the
    `potential` method shapes the step by (gamma - 1) * ceiling alone, whatever the state."""
    ceiling = float(sum(i for i in indicators if i > 0))
    top = float(np.mean(phi >= ceiling - 1e-9))
    flat = ("not shaped" if ceiling == 0 else
            f"shaped by the same (γ − 1)·{ceiling:g}, however near the goal or the danger")
    return (f"potential Φ(s) = max_a Σ_L I(L)·P(L | s, a), in units of α/S (what `potential` "
            f"shapes with): mean {phi.mean():.3f}, sd {phi.std():.3f}, range "
            f"[{phi.min():.3f}, {phi.max():.3f}] over {len(phi):,} states; {top:.1%} of them at "
            f"its ceiling {ceiling:g}, and a step between two of those is {flat}")


def plot(report: Report, path: str | Path, title: str = "") -> Path:
    """The reliability plot: per label, observed frequency (95% Wilson interval) against the
    mean predicted probability of each bin, and the distribution of the predictions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cals = report.labels
    path = Path(path)
    fig, axes = plt.subplots(2, max(len(cals), 1), figsize=(4.5 * max(len(cals), 1), 6.5),
                             gridspec_kw={"height_ratios": [3, 1]}, squeeze=False)
    for k, cal in enumerate(cals):
        ax, hist = axes[0, k], axes[1, k]
        ax.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1, label="calibrated")
        x = np.array([b.mean_p for b in cal.bins])
        y = np.array([b.freq for b in cal.bins])
        err = np.array([[b.freq - b.ci[0], b.ci[1] - b.freq] for b in cal.bins]).T
        colour = "tab:green" if cal.ok else "tab:red"
        ax.errorbar(x, y, yerr=err if len(cal.bins) else None, fmt="o", color=colour,
                    capsize=3, label="observed (95% CI)")
        for b in cal.bins:
            ax.annotate(f"{b.n}", (b.mean_p, b.freq), textcoords="offset points",
                        xytext=(5, -10), fontsize=7, color="dimgrey")
        ax.set(xlim=(-0.02, 1.02), ylim=(-0.02, 1.02), xlabel=f"predicted P({cal.label})",
               ylabel="observed frequency")
        ax.set_title(f"{cal.label}: {'calibrated' if cal.ok else 'MISCALIBRATED'}\n"
                     f"Brier {cal.brier:.3g} vs base rate {cal.base_brier:.3g}",
                     color=colour, fontsize=10)
        ax.legend(loc="upper left", fontsize=8)
        p = report.rollout.probs[cal.label]
        hist.hist(p, bins=np.linspace(0, 1, 21), color="tab:blue", log=True)
        hist.set(xlim=(-0.02, 1.02), xlabel=f"predicted P({cal.label})", ylabel="steps")
    if not cals:
        axes[0, 0].text(0.5, 0.5, "no checkable label", ha="center", va="center")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
    except OSError as err:
        raise DioError(f"cannot write plot {path}: {err.strerror}") from None
    finally:
        plt.close(fig)
    return path


def describe_pack(pack) -> str:
    """Labels, indicators and declared inputs/keys of a validated pack."""
    from problog.logic import Term

    by_pred: dict[str, list[str]] = {}
    for atom in pack.inputs:
        t = Term.from_string(atom)
        by_pred.setdefault(_sig((str(t.functor), t.arity)), []).append(atom)
    lines = [f"{pack.source}: valid rule pack (sha256 {pack.sha256[:12]})"]
    if pack.includes:
        lines.append("includes: " + ", ".join(Path(p).name for p in pack.includes))
    lines.append("labels:")
    lines += [f"  {name:<20} indicator {ind:+g}" for name, ind in pack.labels.items()]
    lines.append(f"inputs (dio_input): {len(pack.inputs)} atoms"
                 + ("" if pack.inputs else " (none declared)"))
    for pred, atoms in sorted(by_pred.items()):
        shown = ", ".join(atoms[:3]) + (", ..." if len(atoms) > 3 else "")
        lines.append(f"  {pred:<20} {len(atoms):>4}  e.g. {shown}")
    lines.append("keys (dio_key): " + (", ".join(sorted(map(_sig, pack.keys))) or "none"))
    if pack.mentioned is None:
        lines.append("note: the pack builds goals dynamically; every fact reaches the engine")
    return "\n".join(lines)
