"""Experiments as data, read by one planner.

``experiments.yml`` beside this module declares, in one place, how much one trial of each
built-in scenario gets at each budget (frames, seeds, deployment episodes, the default weight
axis) and the named experiments (the full leaderboards, the paper's plan with its large-grid
study, the nightly) as blocks of what one ``dio-bench run`` would plan. This module expands
them, or a command line, into :class:`~dio_bench.harness.plan.Cell` s (pure data: the report
counts them against export rows) and, through :func:`~dio_bench.harness.plan.specify`, into
trials with their identities (what the harness runs).

Seed counts, weight axes and the choice of arms are planning, never identity: raising a seed
count in the data adds trials and retires none.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from dio_bench import algorithms
from dio_bench import methods as _methods
from dio_bench.errors import DioError, ScenarioError
from dio_bench.harness.plan import Cell, specify
from dio_bench.harness.spec import TrialSpec
from dio_bench.knowledge import parse_all
from dio_bench.scenarios import Budget, Scenario, families, get, registry, rule_pack

#: the paper's alpha values (its Sec. 7), kept as the named preset ``--alphas paper``
PAPER_ALPHAS = (0.0, 0.5, 1.0, 3.0, 9.0)
DEFAULT_BUDGET = "nightly"
#: block keys that the planner reads (anything else in a block is a mistake in the data)
_BLOCK_KEYS = {"scenario", "methods", "algos", "densities", "alphas", "betas", "rules", "seeds",
               "max_seeds", "knowledge", "tau"}


@lru_cache(maxsize=1)
def data() -> dict[str, Any]:
    """The experiment data (``experiments.yml``), read once."""
    text = resources.files("dio_bench.experiments").joinpath("experiments.yml").read_text()
    loaded = yaml.safe_load(text) or {}
    if not isinstance(loaded.get("budgets"), dict) or not isinstance(
            loaded.get("experiments"), dict):
        raise DioError("experiments.yml needs a 'budgets' and an 'experiments' mapping")
    return loaded


def budgets(scenario: Scenario) -> dict[str, Budget]:
    """A scenario's budgets: the experiment data's where it lists the scenario, else those the
    scenario declares itself (a plugin's)."""
    listed = data()["budgets"].get(scenario.name)
    if listed is None:
        return dict(scenario.budgets)
    return {name: Budget(frames=int(b["frames"]), seeds=int(b["seeds"]),
                         deploy_episodes=int(b["deploy_episodes"]),
                         betas=tuple(float(x) for x in b.get("betas", (0.0, 1.0, 10.0))))
            for name, b in listed.items()}


def check_budget(budget: str, known: Mapping[str, Any], owner: str) -> None:
    """Raise the one-line error for a budget that ``owner`` (a scenario, or an experiment as a
    whole) does not define."""
    if budget not in known:
        raise DioError(f"unknown budget {budget!r} for {owner} (choose from {', '.join(known)})")


def budget_of(scenario: Scenario, budget: str) -> Budget:
    """One of a scenario's budgets, or the one-line error naming those it has."""
    known = budgets(scenario)
    check_budget(budget, known, scenario.name)
    return known[budget]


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
    if any(not v >= 0 for v in values):  # also refuses nan
        raise DioError(f"weights must be >= 0, got {min(values):g}")
    return sorted({float(v) for v in values})


def expand(name: str, *, alphas: Sequence[float] | None = None,
           betas: Sequence[float] | None = None, methods: Sequence[str] = ("dio",),
           algos: Sequence[str] = ("ppo",), seeds: int | None = None,
           budget: str = DEFAULT_BUDGET, frames: int | None = None,
           deploy_episodes: int | None = None, densities: Sequence[float] | None = None,
           rules: str | Path | None = None, hyperparams: Mapping[str, Any] = {},
           taus: Sequence[float] | None = None,
           knowledge: Sequence[str] | None = None) -> list[Cell]:
    """The cells of one ``dio-bench run``: scenario or family × densities × algorithms ×
    methods × weights × seeds, seed-major. Any method at weight 0 is the ``none`` arm, planned
    once; seeds are paired (seed k of every arm trains and deploys on the same environment
    seeds). ``knowledge``: degradations (``KIND:LEVEL``, :mod:`dio_bench.knowledge`); each
    method's arms are planned once per degradation instead of with the knowledge as shipped
    (``none`` reads no knowledge: it stays the paired baseline)."""
    if seeds is not None and seeds < 1:
        raise DioError(f"--seeds must be >= 1, got {seeds}")
    if frames is not None and frames < 1:
        raise DioError(f"--frames must be >= 1, got {frames}")
    if deploy_episodes is not None and deploy_episodes < 1:
        raise DioError(f"--deploy-episodes must be >= 1, got {deploy_episodes}")
    if taus is not None and any(not 0 <= t <= 1 for t in taus):
        raise DioError("--tau takes risk thresholds in [0, 1]")
    # by canonical name: an arm that names a method's defaults is that method's arm
    arms = list({m.name: m for m in map(_methods.get, methods)}.values())
    for a in dict.fromkeys(algos):
        algorithms.get(a)
    override = Path(rules) if rules is not None else None
    degradations = [str(d) for d in parse_all(knowledge)] or [""]
    cells: list[Cell] = []
    for scenario in resolve(name, densities):
        b = budget_of(scenario, budget)
        packs = {m.name: m.rules(scenario, override) for m in arms}
        weights = _weights(scenario, b.betas, alphas, betas)
        for algo in dict.fromkeys(algos):
            hp = algorithms.settings(algo, scenario.family, scenario.hyperparams, hyperparams)
            arms_here: list[tuple[str, float, float | None]] = (
                [("none", 0.0, None)] if 0.0 in weights or any(m.name == "none" for m in arms)
                else [])
            for m in arms:
                if m.name == "none":
                    continue
                if m.weighted:
                    arms_here += [(m.name, w, None) for w in weights if w > 0]
                elif m.default_tau is not None:  # the shield: one arm per threshold
                    arms_here += [(m.name, 0.0, float(t)) for t in taus or (m.default_tau,)]
                else:  # no weight and no threshold (a Lagrangian): one arm
                    arms_here.append((m.name, 0.0, None))
            for method, alpha, tau in arms_here:
                for degraded in ([""] if method == "none" else degradations):
                    for seed in range(seeds if seeds is not None else b.seeds):
                        cells.append(Cell(
                            scenario=scenario, method=method, algo=algo, hyperparams=hp,
                            alpha=alpha, seed=seed, budget=budget,
                            frames=frames if frames is not None else b.frames,
                            deploy_episodes=(deploy_episodes if deploy_episodes is not None
                                             else b.deploy_episodes),
                            rules=packs.get(method), tau=tau, knowledge=degraded))
    # seed-major: a sweep stopped at any point has about as many seeds in every arm, so that
    # its paired comparisons are already usable (sort is stable: the rest keeps plan order)
    cells.sort(key=lambda c: c.seed)
    return cells


def plan(name: str, *, engine: str = "compiled", trusted_rules: bool = False,
         **grid: Any) -> list[TrialSpec]:
    """The trials of one ``dio-bench run`` (``grid``: the arguments of :func:`expand`)."""
    return specify(expand(name, **grid), engine=engine, trusted_rules=trusted_rules)


# ---------------------------------------------------------------------- named experiments
def names() -> list[str]:
    """The named experiments of the data."""
    return list(data()["experiments"])


def experiment(name: str) -> dict[str, Any]:
    """A named experiment's declaration; an unknown name is a one-line error."""
    known = data()["experiments"]
    if name not in known:
        raise DioError(f"unknown experiment {name!r} (known: {', '.join(known)})")
    return known[name]


def baselines() -> list[str]:
    """The field's baselines that the leaderboards' standings place ``dio`` against (the
    ``leaderboard`` experiment's ``baselines``)."""
    return list(experiment("leaderboard").get("baselines", []))


def representatives() -> list[Scenario]:
    """One scenario per registered family: its ``-intermediate`` one, else its first."""
    out = []
    for family, scenarios in sorted(families().items()):
        by_name = {s.name: s for s in scenarios}
        out.append(by_name.get(f"{family}-intermediate", scenarios[0]))
    return out


def _targets(scenario: str) -> list[str]:
    if scenario == "registered":
        return sorted(registry())
    if scenario == "representatives":
        return [s.name for s in representatives()]
    return [scenario]


def _block_seeds(block: Mapping[str, Any], budget: str, seeds: int | None) -> int | None:
    declared = block.get("seeds")
    if isinstance(declared, Mapping):
        declared = declared.get(budget)
    n = seeds if seeds is not None else declared
    cap = block.get("max_seeds")
    if cap is not None:
        n = min(n if n is not None else cap, cap)
    return n


def _block_cells(block: Mapping[str, Any], name: str, budget: str,
                 seeds: int | None) -> list[Cell]:
    rules = block.get("rules")
    alphas = block.get("alphas")
    return expand(name, alphas=PAPER_ALPHAS if alphas == "paper" else alphas,
                  betas=block.get("betas"),
                  methods=block.get("methods", ("dio",)), algos=block.get("algos", ("ppo",)),
                  densities=block.get("densities"), budget=budget,
                  seeds=_block_seeds(block, budget, seeds),
                  rules=rule_pack(rules) if rules is not None else None,
                  taus=block.get("tau"), knowledge=block.get("knowledge"))


def cells(name: str, budget: str | None = None, seeds: int | None = None,
          only: Sequence[str] | None = None) -> list[Cell]:
    """Every cell of the named experiment at ``budget`` (default: the experiment's), without
    repeats, seed-major. ``only``: the blocks' scenarios of these names (a scenario name that
    a block reaches through its family or ``registered`` counts)."""
    exp = experiment(name)
    budget = budget or exp.get("budget", DEFAULT_BUDGET)
    check_experiment_budget(name, budget)
    out: dict[tuple, Cell] = {}
    for block in exp["blocks"]:
        unknown = set(block) - _BLOCK_KEYS
        if unknown:
            raise DioError(f"experiment {name!r}: unknown block key {sorted(unknown)[0]!r}")
        for target in _targets(block["scenario"]):
            for c in _block_cells(block, target, budget, seeds):
                if only is None or c.scenario.name in only:
                    out.setdefault(c.key(), c)  # (the key names the setting)
    return sorted(out.values(), key=lambda c: (c.seed, c.scenario.name, c.algo, c.method,
                                               c.alpha, c.knowledge))


def check_experiment_budget(name: str, budget: str) -> None:
    """The one-line error for a budget that the experiment's first scenario does not define
    (naming the experiment, not that scenario)."""
    first = _targets(experiment(name)["blocks"][0]["scenario"])[0]
    check_budget(budget, budgets(resolve(first)[0]), f"the {name!r} experiment")


def leaderboard_cells(scenario: str) -> list[Cell]:
    """The cells of one scenario's full leaderboard (the ``leaderboard`` experiment's blocks
    with the scenario in place of ``registered``)."""
    exp = experiment("leaderboard")
    budget = exp.get("budget", "full")
    found: dict[tuple, Cell] = {}
    for block in exp["blocks"]:
        if block["scenario"] in ("registered", scenario):
            for c in _block_cells(block, scenario, budget, None):
                found.setdefault(c.key(), c)  # `none` is in every block's plan: once
    return list(found.values())


def leaderboard_command(scenario: str) -> str:
    """The command that runs (and resumes) scenario ``scenario``'s full leaderboard."""
    exp = experiment("leaderboard")
    methods = [m for b in exp["blocks"] for m in b.get("methods", ("dio",))]
    return (f"`dio-bench run {scenario} --budget {exp.get('budget', 'full')} --methods "
            f"{' '.join(dict.fromkeys(methods))}`")
