"""Checking scenarios and rule packs: the scenario contract and the calibration of a pack.

Two questions, one module:

* :func:`contract` — does a scenario keep the promises the harness relies on? Its
  environment passes gymnasium's ``check_env`` (PettingZoo's ``parallel_api_test`` for a
  multi-agent one), every episode of random rollouts ends in exactly one valid outcome, the
  adapter emits plain ground facts inside the pack's declared inputs and keys, the compiled
  engine agrees with the reference engine on the states it visits, and the smoke budget holds
  at least one learning update of every algorithm. ``dio-bench check --scenario S`` prints it;
  ``tests/test_contract.py`` runs it for every registered scenario (plugins included).

* :func:`calibration` — does a rule pack describe the scenario's world? Random rollouts
  (seeded) ask the oracle for P(L | s_t, a_t) *before* each step and record whether L was
  realised on that step (``scenario.realised[L](info)``). Per label: a reliability table
  (:func:`reliability`), the Brier score against the base rate's, and a verdict
  (:func:`verdict`). ``dio-bench check PACK --scenario S`` prints it and draws the reliability
  plot (:func:`plot`).

The verdict rule: a label is **MISCALIBRATED** when its Brier skill score against the base
rate is below 0 (the pack predicts worse than always answering the observed base rate), or
when some probability bin's observed frequency is beyond its binomial noise: a two-sided exact
binomial test of the bin's event count against its mean predicted probability, at level
:data:`ALPHA` divided by the number of bins (Bonferroni). Otherwise it is **calibrated**. (The
binomial with the bin's mean is wider than the exact Poisson-binomial of the bin's varying
probabilities, so the test errs towards "calibrated".)
"""

from __future__ import annotations

import contextlib
import copy
import inspect
import io
import math
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from dio_bench.errors import DioError
from dio_bench.scenarios import OUTCOMES, Scenario

#: probability bins of the reliability table (upper bound of the last one just above 1)
BINS = (0.0, 0.01, 0.05, 0.1, 0.2, 0.4, 0.6, 1.0 + 1e-9)
#: family-wise level of the per-bin binomial tests (Bonferroni over the non-empty bins)
ALPHA = 1e-3
#: agreement required of the compiled and the reference engine
ENGINE_TOLERANCE = 1e-9
#: at most this fraction of the sampled states may carry a fact outside the declared inputs
#: (e.g. a 4th obstacle stacked in one cell: exact, but a new circuit for that state)
UNDECLARED_TOLERANCE = 0.01

Result = tuple[str, bool, str]


# ---------------------------------------------------------------------- rollouts
@dataclass
class Rollout:
    """What random rollouts of a scenario saw, one entry per agent step.

    ``facts[i]`` are the adapter's facts of (s_t, a_t) of step i (read before the step),
    ``infos[i]`` that step's ``info``; ``probs[label][i]`` the oracle's P(label) for it (when
    an oracle was given) and ``realised[label][i]`` 1.0 when the label happened on the step
    (for every label the scenario can realise).
    """

    scenario: str
    seed: int
    facts: list[list[str]] = field(default_factory=list)
    infos: list[dict[str, Any]] = field(default_factory=list)
    probs: dict[str, np.ndarray] = field(default_factory=dict)
    realised: dict[str, np.ndarray] = field(default_factory=dict)
    #: episodes that ended (for a multi-agent scenario: agent episodes)
    episodes: int = 0
    outcomes: Counter = field(default_factory=Counter)
    #: violations of the outcome protocol, as sentences (at most a few are kept)
    outcome_errors: list[str] = field(default_factory=list)
    #: episodes still running when the step limit stopped the rollout
    unfinished: int = 0

    @property
    def steps(self) -> int:
        return len(self.facts)


def _policy(space, rng: np.random.Generator, action_probs: Sequence[float] | None):
    """A seeded random policy: uniform over a Discrete space (or ``action_probs``), else the
    space's own (seeded) sampler."""
    n = getattr(space, "n", None)
    if n is not None and getattr(space, "start", 0) == 0:
        n = int(n)
        if action_probs is not None:
            if len(action_probs) != n:
                raise DioError(f"action_probs has {len(action_probs)} entries, the action "
                               f"space {n} actions")
            return lambda: int(rng.choice(n, p=action_probs))
        return lambda: int(rng.integers(n))
    if action_probs is not None:
        raise DioError("action_probs needs a Discrete action space")
    space.seed(int(rng.integers(2**31)))
    return space.sample


def _outcome_step(ro: Rollout, info: Mapping[str, Any], last: bool, where: str) -> None:
    outcome = info.get("outcome")
    if last:
        if outcome not in OUTCOMES:
            _violation(ro, f"{where}: the last step has info['outcome'] = {outcome!r}, not one "
                           f"of {', '.join(OUTCOMES)}")
        else:
            ro.outcomes[outcome] += 1
    elif outcome is not None:
        _violation(ro, f"{where}: info['outcome'] = {outcome!r} on a step that did not end "
                       f"the episode")


def _violation(ro: Rollout, text: str) -> None:
    if len(ro.outcome_errors) < 5:
        ro.outcome_errors.append(text)


def rollout(scenario: Scenario, oracle=None, *, episodes: int | None = None,
            steps: int | None = None, seed: int = 0,
            action_probs: Sequence[float] | None = None) -> Rollout:
    """Random rollouts of ``scenario`` until ``episodes`` episodes ended or ``steps`` steps
    were taken (whichever comes first; at least one must be given).

    Single-env scenarios: episode k is ``env.reset(seed=seed + k)``; actions come from
    ``numpy.random.default_rng(seed)`` (uniform, or ``action_probs`` over a Discrete space).
    Scenarios with a ``make_vec`` hook (multi-agent) run one copy of their VecEnv, seeded
    ``seed``, every slot with its own random action; idle slots (``info["active"]`` false)
    are not steps. ``oracle``: fills :attr:`Rollout.probs` (one batched query at the end).
    """
    if episodes is None and steps is None:
        raise DioError("a rollout needs a number of episodes or of steps")
    ro = Rollout(scenario=scenario.name, seed=seed)
    rng = np.random.default_rng(seed)
    if scenario.make_vec is None:
        _rollout_env(scenario, ro, rng, episodes, steps, action_probs)
    else:
        _rollout_vec(scenario, ro, rng, episodes, steps, action_probs)
    for label, fn in scenario.realised.items():
        ro.realised[label] = np.array([float(fn(info)) for info in ro.infos], dtype=np.float64)
    if oracle is not None:
        probs = (oracle.query_batch(ro.facts) if ro.facts
                 else np.zeros((0, len(oracle.labels))))
        ro.probs = {label: np.asarray(probs[:, k], dtype=np.float64)
                    for k, label in enumerate(oracle.labels)}
    return ro


def _rollout_env(scenario, ro, rng, episodes, steps, action_probs) -> None:
    env = scenario.env()
    try:
        act = _policy(env.action_space, rng, action_probs)
        env.reset(seed=ro.seed)
        running = True
        while (episodes is None or ro.episodes < episodes) and (steps is None or ro.steps < steps):
            action = act()
            ro.facts.append(list(scenario.adapter(env.unwrapped, action)))
            _, _, terminated, truncated, info = env.step(action)
            info = dict(info)
            ro.infos.append(info)
            last = bool(terminated or truncated)
            _outcome_step(ro, info, last, f"episode {ro.episodes} step {ro.steps}")
            running = not last
            if last:
                ro.episodes += 1
                if episodes is None or ro.episodes < episodes:
                    env.reset(seed=ro.seed + ro.episodes)
                    running = True
        ro.unfinished = int(running and steps is not None and ro.steps >= steps)
    finally:
        env.close()


def _rollout_vec(scenario, ro, rng, episodes, steps, action_probs) -> None:
    from dio_bench.harness.trial import make_vec
    from dio_bench.shaping import adapter_targets

    venv = make_vec(scenario, 1, ro.seed)
    try:
        targets = adapter_targets(venv)
        act = _policy(venv.action_space, rng, action_probs)
        venv.reset()
        running = np.zeros(venv.num_envs, dtype=bool)
        while (episodes is None or ro.episodes < episodes) and (steps is None or ro.steps < steps):
            actions = np.array([act() for _ in range(venv.num_envs)])
            facts = [list(scenario.adapter(t, a)) for t, a in zip(targets, actions)]
            _, _, dones, infos = venv.step(actions)
            for k, info in enumerate(infos):
                if not info.get("active", True):
                    continue
                info = {key: v for key, v in info.items() if key != "terminal_observation"}
                ro.facts.append(facts[k])
                ro.infos.append(info)
                _outcome_step(ro, info, bool(dones[k]), f"slot {k} step {ro.steps}")
                running[k] = not dones[k]
                ro.episodes += int(dones[k])
        ro.unfinished = int(running.sum())
    finally:
        venv.close()


def stepped_frequency(env, action, realised: Callable[[Mapping[str, Any]], float], n: int,
                      seed: int = 0) -> float:
    """How often ``realised(info)`` holds when ``n`` deep copies of ``env`` (each with its own
    generator ``numpy.random.default_rng(seed + i)`` as ``unwrapped.np_random``) take one step
    with ``action``: the environment's own answer to P(label | s_t, a_t), to compare with the
    oracle's (the environment's randomness must come from ``unwrapped.np_random``)."""
    hits = 0.0
    for i in range(n):
        c = copy.deepcopy(env)
        c.unwrapped.np_random = np.random.default_rng(seed + i)
        _, _, _, _, info = c.step(action)
        hits += float(realised(info))
    return hits / n


# ---------------------------------------------------------------------- calibration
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
                bins: Sequence[float] = BINS) -> Report:
    """Roll ``scenario`` out under a seeded random policy and judge every label of the pack
    at ``pack_path`` (see the module docstring)."""
    from dio_bench.oracle import Oracle

    if episodes is not None and episodes < 1:
        raise DioError(f"--episodes must be >= 1, got {episodes}")
    oracle = Oracle.from_file(pack_path, trusted=trusted)
    ro = rollout(scenario, oracle, episodes=episodes, steps=steps, seed=seed,
                 action_probs=action_probs)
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
    return "\n".join(lines)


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


# ---------------------------------------------------------------------- the contract
def _guard(name: str, fn: Callable[[], tuple[bool, str]]) -> Result:
    try:
        ok, detail = fn()
    except DioError as err:
        return name, False, str(err)
    except Exception as err:  # noqa: BLE001 - a contract reports, it does not crash
        text = " ".join(str(err).split()) or type(err).__name__
        return name, False, f"{type(err).__name__}: {text[:300]}"
    return name, bool(ok), detail


def _check_rules(scenario: Scenario) -> tuple[bool, str]:
    from dio_bench.oracle.rulepack import RulePack

    pack = RulePack.from_file(scenario.rules)
    detail = f"{Path(scenario.rules).name}: labels {', '.join(pack.labels)}"
    ok = True
    unknown = sorted(set(scenario.realised) - set(pack.labels))
    if scenario.placebo_rules is not None:
        placebo = RulePack.from_file(scenario.placebo_rules)
        if set(placebo.labels) != set(pack.labels):
            ok = False
            detail += (f"; placebo {Path(scenario.placebo_rules).name} has labels "
                       f"{', '.join(placebo.labels)}, not the pack's")
        else:
            detail += f"; placebo {Path(scenario.placebo_rules).name} has the same labels"
    if unknown:
        detail += f"; realised also names {', '.join(unknown)} (not labels of the pack)"
    return ok, detail


def _check_api(scenario: Scenario) -> tuple[bool, str]:
    import gymnasium as gym

    env = scenario.env()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if _is_parallel(env):
                from pettingzoo.test import parallel_api_test

                with contextlib.redirect_stdout(io.StringIO()):
                    parallel_api_test(env, num_cycles=50)
                what = "pettingzoo parallel_api_test"
            elif isinstance(env, gym.Env):
                from gymnasium.utils.env_checker import check_env

                check_env(env, skip_render_check=True)
                what = "gymnasium check_env"
            elif scenario.make_vec is not None:
                return True, (f"make_env gives a {type(env).__name__} (no PettingZoo parallel "
                              f"env to test): checked through its make_vec VecEnv only")
            else:
                return False, (f"make_env gives a {type(env).__name__}: neither a gymnasium "
                               f"Env nor a PettingZoo ParallelEnv")
    finally:
        with contextlib.suppress(Exception):
            env.close()
    msgs = sorted({" ".join(str(w.message).replace("\x1b[33m", "").replace("\x1b[0m", "")
                            .split())[:90] for w in caught})
    return True, what + " passed" + (f" ({len(msgs)} warning(s): {'; '.join(msgs)})"
                                     if msgs else "")


def _is_parallel(env) -> bool:
    try:
        from pettingzoo import ParallelEnv
    except ImportError:
        return False
    return isinstance(env, ParallelEnv)


def _check_outcomes(ro: Rollout) -> tuple[bool, str]:
    counts = ", ".join(f"{o} {ro.outcomes.get(o, 0)}" for o in OUTCOMES)
    detail = (f"{ro.episodes} episode(s) in {ro.steps} random steps: {counts}"
              + (f"; {ro.unfinished} still running at the step limit" if ro.unfinished else ""))
    if ro.outcome_errors:
        return False, "; ".join(ro.outcome_errors[:3])
    if ro.episodes == 0:
        return False, detail + " (no episode ended: nothing was checked)"
    return True, detail


def _check_facts(scenario: Scenario, ro: Rollout) -> tuple[bool, str]:
    from dio_bench.oracle.compiled import parse_fact
    from dio_bench.oracle.rulepack import RulePack

    pack = RulePack.from_file(scenario.rules)
    universe, keys, mentioned = set(pack.inputs), set(pack.keys), pack.mentioned
    bad, undeclared_states, example = [], 0, None
    for facts in ro.facts:
        outside = None
        for fact in facts:
            if not isinstance(fact, str):
                bad.append(repr(fact))
                continue
            parsed = parse_fact(fact)
            if parsed is None:
                bad.append(fact)
                continue
            atom, _, sig = parsed
            if atom in universe or sig in keys:
                continue
            if mentioned is not None and sig not in mentioned:
                continue  # the engine drops it: it cannot change a label
            outside = outside or fact
        if outside is not None:
            undeclared_states += 1
            example = example or outside
    if bad:
        return False, f"{len(bad)} fact(s) are not plain ground facts, e.g. {bad[0]!r}"
    n = max(ro.steps, 1)
    unused, never, (seen, total) = vocabulary(pack, ro.facts)
    detail = (f"{ro.steps} states; {undeclared_states} with a fact outside the declared "
              f"inputs/keys" + (f" (e.g. {example})" if example else "")
              + (f"; {seen} of {total} input atoms seen" if total else ""))
    if unused:
        detail += f"; unused by the pack: {', '.join(unused)}"
    if never:
        detail += f"; never emitted: {', '.join(never)}"
    if ro.steps == 0:
        return False, "no states sampled"
    return undeclared_states / n <= UNDECLARED_TOLERANCE, detail


def _check_engines(scenario: Scenario, ro: Rollout, n_states: int, seed: int) -> tuple[bool, str]:
    from dio_bench.oracle import Oracle
    from dio_bench.oracle.rulepack import RulePack

    pack = RulePack.from_file(scenario.rules)
    compiled, reference = Oracle(pack, engine="compiled"), Oracle(pack, engine="reference")
    distinct = list({tuple(sorted(f)): f for f in ro.facts}.values())
    if not distinct:
        return False, "no states sampled"
    probs = compiled.query_batch(distinct)
    rng = np.random.default_rng(seed)
    informative = [i for i in range(len(distinct)) if np.any((probs[i] > 0) & (probs[i] < 1))]
    others = [i for i in range(len(distinct)) if i not in set(informative)]
    half = n_states // 2
    pick = list(rng.permutation(informative)[:half])
    pick += list(rng.permutation(others)[:n_states - len(pick)])
    pick += [i for i in rng.permutation(informative) if i not in set(pick)][:n_states - len(pick)]
    worst, where = 0.0, None
    for i in pick:
        ref = np.array([reference.query(distinct[i])[label] for label in reference.labels])
        diff = float(np.max(np.abs(ref - probs[i]))) if len(ref) else 0.0
        if diff > worst:
            worst, where = diff, distinct[i]
    detail = (f"{len(pick)} of {len(distinct)} distinct states ({len(set(pick) & set(informative))}"
              f" with 0 < P < 1): max |compiled - reference| = {worst:.2g}")
    if worst > ENGINE_TOLERANCE:
        return False, detail + f" at {where}"
    return True, detail


def smoke_updates(scenario: Scenario) -> list[Result]:
    """Per algorithm: does the smoke budget hold at least one learning update? On-policy
    (PPO, A2C): ``n_steps x slots <= frames``; off-policy (DQN): the first rollout of
    ``train_freq`` steps past ``learning_starts`` ends within the frames. Slots are
    ``n_envs`` times the slots of one copy (the agents of a multi-agent scenario)."""
    from dio_bench import algorithms

    budget = scenario.budgets.get("smoke")
    if budget is None:
        return [("smoke", False, "the scenario has no 'smoke' budget")]
    per_copy, space = _slots_and_space(scenario)
    out = []
    for name, algo in algorithms.ALGORITHMS.items():
        key = f"smoke[{name}]"
        try:
            hp = algorithms.resolve(name, scenario.family, scenario.hyperparams)
            params = inspect.signature(algo.cls().__init__).parameters
        except Exception as err:  # noqa: BLE001
            out.append((key, False, f"{type(err).__name__}: {err}"))
            continue
        slots = int(hp.get("n_envs", 1)) * per_copy

        def default(k):
            return hp.get(k, params[k].default if k in params else None)

        if _on_policy(algo.cls()):
            need = int(default("n_steps")) * slots
            rule = f"n_steps {default('n_steps')} x {slots} slot(s) = {need:,}"
        elif "learning_starts" in params and "train_freq" in params:
            if getattr(space, "n", None) is None and name == "dqn":
                out.append((key, True, "not applicable (needs a Discrete action space)"))
                continue
            freq = default("train_freq")
            if isinstance(freq, (tuple, list)):
                if len(freq) < 2 or str(freq[1]) != "step":
                    out.append((key, True, f"train_freq {freq!r}: counted in episodes, "
                                           f"not checked"))
                    continue
                freq = freq[0]
            chunk = int(freq) * slots
            starts = int(default("learning_starts"))
            need = (starts // chunk + 1) * chunk
            rule = f"learning_starts {starts:,}, then every {freq} x {slots} slot(s): {need:,}"
        else:
            out.append((key, True, "no known update rule: not checked"))
            continue
        ok = need <= budget.frames
        out.append((key, ok, f"{rule} {'<=' if ok else '>'} {budget.frames:,} smoke frames"))
    return out


def _on_policy(cls) -> bool:
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    return issubclass(cls, OnPolicyAlgorithm)


def _slots_and_space(scenario: Scenario):
    if scenario.make_vec is None:
        env = scenario.env()
        try:
            return 1, env.action_space
        finally:
            env.close()
    venv = scenario.make_vec(scenario, 1, 0)
    try:
        return int(venv.num_envs), venv.action_space
    finally:
        venv.close()


def contract(scenario: Scenario, *, episodes: int = 10, steps: int = 1500, seed: int = 0,
             engine_states: int = 12) -> list[Result]:
    """The scenario contract: ``(check, ok, detail)`` per check (see the module docstring).

    Random rollouts stop after ``episodes`` episodes or ``steps`` steps, whichever first (a
    huge environment such as gridworld-paper is sampled, not skipped)."""
    results = [_guard("rules", lambda: _check_rules(scenario)),
               _guard("api", lambda: _check_api(scenario))]
    holder: dict[str, Rollout] = {}

    def do_rollout() -> tuple[bool, str]:
        holder["ro"] = rollout(scenario, episodes=episodes, steps=steps, seed=seed)
        return _check_outcomes(holder["ro"])

    results.append(_guard("outcomes", do_rollout))
    if "ro" in holder:
        ro = holder["ro"]
        results.append(_guard("facts", lambda: _check_facts(scenario, ro)))
        results.append(_guard("engines", lambda: _check_engines(scenario, ro, engine_states,
                                                                seed)))
    else:
        results += [("facts", False, "not checked: the rollout failed"),
                    ("engines", False, "not checked: the rollout failed")]
    try:
        results += smoke_updates(scenario)
    except Exception as err:  # noqa: BLE001
        results.append(("smoke", False, f"{type(err).__name__}: {err}"))
    return results


def format_contract(name: str, results: Sequence[Result]) -> str:
    width = max(len(c) for c, _, _ in results)
    lines = [f"contract of {name}:"]
    lines += [f"  {'ok  ' if ok else 'FAIL'}  {c:<{width}}  {d}" for c, ok, d in results]
    failed = [c for c, ok, _ in results if not ok]
    lines.append(f"{len(results) - len(failed)} of {len(results)} checks passed"
                 + (f"; failed: {', '.join(failed)}" if failed else ""))
    return "\n".join(lines)
