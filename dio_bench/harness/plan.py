"""Plan: expand a command line (scenario or family × densities × alphas × seeds) into trials."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Sequence

from dio_bench.errors import DioError, ScenarioError
from dio_bench.harness.trial import Convergence, TrialSpec
from dio_bench.oracle.rulepack import RulePack
from dio_bench.scenarios import Scenario, families, get, registry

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
    out = []
    for d in densities:
        wanted = first.with_params(**{first.density_param: float(d)})
        # the same setting as a registered scenario is that scenario (one identity per trial)
        out.append(next((s for s in fams[first.family] if dict(s.params) == dict(wanted.params)),
                        wanted))
    return out


def plan(name: str, *, alphas: Sequence[float] = PAPER_ALPHAS, seeds: int | None = None,
         budget: str = DEFAULT_BUDGET, frames: int | None = None,
         deploy_episodes: int | None = None, densities: Sequence[float] | None = None,
         rules: str | Path | None = None, engine: str = "compiled",
         convergence: Convergence | None = None) -> list[TrialSpec]:
    """The trials of one ``dio-bench run``, in a stable order."""
    if any(a < 0 for a in alphas):
        raise DioError(f"alpha must be >= 0, got {min(alphas):g}")
    if seeds is not None and seeds < 1:
        raise DioError(f"--seeds must be >= 1, got {seeds}")
    if frames is not None and frames < 1:
        raise DioError(f"--frames must be >= 1, got {frames}")
    if deploy_episodes is not None and deploy_episodes < 0:
        raise DioError(f"--deploy-episodes must be >= 0, got {deploy_episodes}")
    if densities and any(not 0 <= d < 1 for d in densities):
        raise DioError("densities must lie in [0, 1)")
    specs = []
    for scenario in resolve(name, densities):
        if budget not in scenario.budgets:
            raise DioError(f"unknown budget {budget!r} for {scenario.name} "
                           f"(choose from {', '.join(scenario.budgets)})")
        b = scenario.budgets[budget]
        pack_path = Path(rules) if rules is not None else scenario.rules
        pack = RulePack.from_file(pack_path)  # validate before anything trains
        conv = convergence or Convergence(min_frames=b.min_frames)
        n_frames = frames if frames is not None else b.frames
        if frames is not None and conv.min_frames is not None:
            conv = replace(conv, min_frames=min(conv.min_frames, frames))
        for alpha in alphas:
            for seed in range(seeds if seeds is not None else b.seeds):
                specs.append(TrialSpec(
                    scenario=scenario.name, params=dict(scenario.params), alpha=float(alpha),
                    seed=seed, budget=budget, frames=n_frames,
                    deploy_episodes=deploy_episodes if deploy_episodes is not None else b.deploy_episodes,
                    n_envs=b.n_envs, resolution=b.resolution, rules=str(pack_path.resolve()),
                    rules_sha=pack.sha256, convergence=conv, engine=engine))
    return specs
