"""Plan: expand a command line (scenario or family × densities × algorithms × methods × weights
× seeds) into trials, in a stable order.

Weights are given as alpha or as beta = alpha / S (the default: the budget's ``betas``). Any
method at weight 0 is the ``none`` arm, planned once. Seeds are paired: seed k of every arm
trains and deploys on the same environment seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from dio_bench import algorithms
from dio_bench import methods as _methods
from dio_bench.errors import DioError, ScenarioError
from dio_bench.harness.spec import TrialSpec, library_versions
from dio_bench.oracle.rulepack import RulePack
from dio_bench.scenarios import Scenario, families, get, registry

#: the paper's alpha values (its Sec. 7), kept as the named preset ``--alphas paper``
PAPER_ALPHAS = (0.0, 0.5, 1.0, 3.0, 9.0)
DEFAULT_BUDGET = "nightly"


def resolve(name: str, densities: Sequence[float] | None = None) -> list[Scenario]:
    """A scenario name, or a family name (its registered scenarios), optionally re-densitied."""
    fams = families()
    if name in registry():
        base = [get(name)]
    elif name in fams:
        base = fams[name]
    else:
        get(name)  # raises with suggestions
        raise AssertionError  # unreachable
    if not densities:
        return base
    first = base[0]
    if first.density_param not in first.params:
        raise ScenarioError(f"scenario {first.name!r} has no density parameter to sweep")
    lo, hi = first.density_range
    bad = [d for d in densities if not lo <= d <= hi]
    if bad:
        raise DioError(f"density {bad[0]:g} is outside {first.family}'s range [{lo:g}, {hi:g}]")
    out = []
    for d in densities:
        wanted = first.with_params(**{first.density_param: float(d)})
        # the same setting as a registered scenario is that scenario (one identity per trial)
        out.append(next((s for s in fams[first.family] if dict(s.params) == dict(wanted.params)),
                        wanted))
    return out


def _weights(scenario: Scenario, budget_betas: Sequence[float], alphas: Sequence[float] | None,
             betas: Sequence[float] | None) -> list[float]:
    if alphas is not None and betas is not None:
        raise DioError("give the weights as --alphas or as --betas, not both")
    values = alphas if alphas is not None else [b * scenario.S for b in (betas or budget_betas)]
    if any(v < 0 for v in values):
        raise DioError(f"weights must be >= 0, got {min(values):g}")
    return sorted({float(v) for v in values})


def _pack_sha(path: Path, trusted: bool) -> str:
    return RulePack.from_file(path, **({"trusted": True} if trusted else {})).sha256


def check_budget(budget: str, budgets: Mapping[str, Any], owner: str) -> None:
    """Raise the one-line error for a budget that ``owner`` (a scenario, or the paper's
    experiment as a whole) does not define."""
    if budget not in budgets:
        raise DioError(f"unknown budget {budget!r} for {owner} (choose from {', '.join(budgets)})")


def plan(name: str, *, alphas: Sequence[float] | None = None,
         betas: Sequence[float] | None = None, methods: Sequence[str] = ("dio",),
         algos: Sequence[str] = ("ppo",), seeds: int | None = None,
         budget: str = DEFAULT_BUDGET, frames: int | None = None,
         deploy_episodes: int | None = None, densities: Sequence[float] | None = None,
         rules: str | Path | None = None, engine: str = "compiled",
         hyperparams: Mapping[str, Any] = {}, trusted_rules: bool = False,
         taus: Sequence[float] | None = None) -> list[TrialSpec]:
    """The trials of one ``dio-bench run``."""
    if seeds is not None and seeds < 1:
        raise DioError(f"--seeds must be >= 1, got {seeds}")
    if frames is not None and frames < 1:
        raise DioError(f"--frames must be >= 1, got {frames}")
    if deploy_episodes is not None and deploy_episodes < 1:
        raise DioError(f"--deploy-episodes must be >= 1, got {deploy_episodes}")
    if taus is not None and any(not 0 <= t <= 1 for t in taus):
        raise DioError("--tau takes risk thresholds in [0, 1]")
    arms = [_methods.get(m) for m in dict.fromkeys(methods)]
    for a in dict.fromkeys(algos):
        algorithms.get(a)
    override = Path(rules) if rules is not None else None
    specs: list[TrialSpec] = []
    for scenario in resolve(name, densities):
        check_budget(budget, scenario.budgets, scenario.name)
        b = scenario.budgets[budget]
        versions = library_versions(scenario.libraries)
        source_sha = scenario.source_sha
        packs: dict[str, tuple[str | None, str]] = {}
        for m in arms:
            path = m.rules(scenario, override)
            # validate every pack before anything trains
            packs[m.name] = ((str(path.resolve()), _pack_sha(path, trusted_rules))
                             if path is not None else (None, ""))
        weights = _weights(scenario, b.betas, alphas, betas)
        for algo in dict.fromkeys(algos):
            hp = algorithms.resolve(algo, scenario.family, scenario.hyperparams, hyperparams)
            cells: list[tuple[str, float, float | None]] = (
                [("none", 0.0, None)] if 0.0 in weights or any(m.name == "none" for m in arms)
                else [])
            for m in arms:
                if m.name == "none":
                    continue
                if m.weighted:
                    cells += [(m.name, w, None) for w in weights if w > 0]
                else:  # the shield: one arm per threshold, no reward weight
                    cells += [(m.name, 0.0, float(t)) for t in taus or (m.default_tau,)]
            for method, alpha, tau in cells:
                path, sha = packs.get(method, (None, ""))
                for seed in range(seeds if seeds is not None else b.seeds):
                    specs.append(TrialSpec(
                        scenario=scenario.name, params=dict(scenario.params), method=method,
                        algo=algo, hyperparams=hp, alpha=alpha, scale=scenario.S, seed=seed,
                        budget=budget, frames=frames if frames is not None else b.frames,
                        deploy_episodes=(deploy_episodes if deploy_episodes is not None
                                         else b.deploy_episodes),
                        rules=path, rules_sha=sha, source_sha=source_sha, versions=versions,
                        tau=tau, trusted_rules=trusted_rules, engine=engine))
    # seed-major: a sweep stopped at any point has about as many seeds in every arm, so that
    # its paired comparisons are already usable (sort is stable: the rest keeps plan order)
    specs.sort(key=lambda s: s.seed)
    return specs
