"""The ``dio-bench`` command line: it only composes plan -> executor -> store -> report."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Sequence

from dio_bench import __version__
from dio_bench.errors import DioError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit status 2), not a usage dump."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _nonneg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number: {text!r}") from None
    if not value >= 0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"weights must be >= 0, got {text}")
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"weights must be finite, got {text}")
    return value


def _count(most: int):
    """An argparse type: a whole number in 1..``most`` (a count that a trial's record, the
    store and the learners can hold)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid whole number: {text!r}") from None
        if not 1 <= value <= most:
            raise argparse.ArgumentTypeError(f"must be in 1..{most:,}, got {text}")
        return value
    return parse


#: the largest counts a flag takes (far above any budget; a store's integers are 64-bit)
MOST_SEEDS, MOST_FRAMES, MOST_EPISODES, MOST_WORKERS = 100_000, 10**12, 10**7, 4096


def _check_workers(workers: int | None) -> None:
    if workers is not None and workers < 1:
        raise DioError(f"--workers must be >= 1, got {workers}")


def _alpha(text: str) -> float | str:
    return "paper" if text == "paper" else _nonneg(text)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="dio-bench", description="Benchmark Domain Informed Oracles (ProbLog reward "
                "shaping) across scenarios, seeds and alphas.")
    p.add_argument("--version", action="version", version=f"dio-bench {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("list", help="scenarios, densities, rule packs and budgets")

    r = sub.add_parser("run", help="train and deploy a scenario's trials, print its leaderboard")
    r.add_argument("scenario", help="a scenario, a family, or an experiment name (dio-bench "
                   "list): an experiment plans its own arms, weights and seeds")
    w = r.add_mutually_exclusive_group()
    w.add_argument("--betas", type=_nonneg, nargs="+", default=None, metavar="B",
                   help="weights as beta = alpha / S (default: the budget's betas)")
    w.add_argument("--alphas", type=_alpha, nargs="+", default=None, metavar="A",
                   help="weights as alpha, or 'paper' for the paper's 0 0.5 1 3 9")
    r.add_argument("--methods", nargs="+", default=None, metavar="M",
                   help="dio | penalty | placebo | potential | shield | lagrangian | "
                   "dio-lagrangian | plpg | none (default dio; weight 0 is none); "
                   "NAME:SETTING=VALUE changes a method's setting for its arm "
                   "(plpg:safety_weight=2)")
    r.add_argument("--tau", type=float, nargs="+", default=None, metavar="T",
                   help="the shield's risk thresholds (default 0.1)")
    r.add_argument("--algo", nargs="+", default=None, metavar="ALGO",
                   help="ppo | a2c | dqn (default ppo)")
    r.add_argument("--hyperparams", nargs="+", default=[], metavar="KEY=VALUE",
                   help="override algorithm settings for this run (part of each trial's id)")
    r.add_argument("--seeds", type=_count(MOST_SEEDS), default=None,
                   help="seeds per arm (default: budget's)")
    r.add_argument("--budget", default=None, help="smoke | nightly | full (default nightly; an "
                   "experiment's own)")
    r.add_argument("--frames", type=_count(MOST_FRAMES), default=None,
                   help="override the budget's frames/trial")
    r.add_argument("--deploy-episodes", type=_count(MOST_EPISODES), default=None,
                   help="override deployment episodes")
    r.add_argument("--densities", type=float, nargs="+", default=None, metavar="D",
                   help="sweep the scenario's density parameter")
    r.add_argument("--rules", default=None, help="use another rule pack (.pl) for dio")
    r.add_argument("--knowledge", nargs="+", default=None, metavar="KIND:LEVEL",
                   help="degrade the knowledge each method reads, one arm per value: "
                   "miscalibrated:DELTA, conservative:DELTA, incomplete:FRACTION|PRED/N, "
                   "noisy:Q, delayed:STEPS (part of each trial's id; `none` stays the "
                   "baseline)")
    r.add_argument("--trust-rules", action="store_true",
                   help="allow rule packs to load code or files (recorded in the provenance)")
    r.add_argument("--engine", default="compiled", choices=["compiled", "reference"],
                   help="oracle engine (same answers; reference is slow)")
    r.add_argument("--workers", type=_count(MOST_WORKERS), default=None,
                   help="parallel trials (default: cores)")
    r.add_argument("--executor", default="local", choices=["local", "ray"])
    r.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    r.add_argument("--results", default=None, help="SQLite store (default $DIO_BENCH_RESULTS "
                   "or ./dio-results.sqlite)")
    r.add_argument("--export", default=None, metavar="CSV",
                   help="grow this export as trials finish (the plan's trials the store already "
                        "holds join it first); trials already in it are skipped")
    r.add_argument("--leaderboards", default="leaderboards", help="where tables are written")
    r.add_argument("--tensorboard", default=None, metavar="DIR",
                   help="log each trial's training curves here (SB3's TensorBoard logger; "
                   "environment and shaped return apart)")
    r.add_argument("--no-progress", action="store_true", help="no progress display")
    r.add_argument("--dry-run", action="store_true",
                   help="print planned, done and pending trials and the time left; train nothing")

    e = sub.add_parser("export", help="write a store's finished trials as a compact CSV")
    e.add_argument("--results", default=None)
    e.add_argument("--out", required=True, metavar="FILE.csv")

    lb = sub.add_parser("leaderboard", help="regenerate leaderboards (tables, figures)")
    src = lb.add_mutually_exclusive_group()
    src.add_argument("--results", default=None, help="from a store")
    src.add_argument("--from", dest="source", default=None, action="append", metavar="CSV",
                     help="from an export (e.g. leaderboards/trials.csv); again to merge more, "
                     "such as a verified bundle's DIR/rows.csv (marked external)")
    lb.add_argument("--out", default="leaderboards")
    lb.add_argument("--no-figures", action="store_true")

    st = sub.add_parser("site", help="the leaderboards as a static site of self-contained "
                        "HTML (works from file://)")
    st.add_argument("--from", dest="source", default=["leaderboards/trials.csv"],
                    action="append", metavar="CSV",
                    help="an export (default leaderboards/trials.csv); again to merge more")
    st.add_argument("--out", required=True, metavar="DIR")
    st.add_argument("--no-figures", action="store_true")

    sm = sub.add_parser("submit", help="bundle an export's trials so that others can verify "
                        "and merge them")
    sm.add_argument("--export", required=True, metavar="FILE.csv", help="the trials to submit")
    sm.add_argument("--out", required=True, metavar="DIR", help="a new or empty directory")

    vf = sub.add_parser("verify", help="check a bundle's rows against their ids and rerun "
                        "some of its trials here")
    vf.add_argument("bundle", metavar="DIR", help="a directory written by dio-bench submit")
    vf.add_argument("--trials", type=_count(MOST_SEEDS), default=1,
                    help="trials to rerun, chosen at random (default 1)")
    vf.add_argument("--seed", type=int, default=None,
                    help="pick the rerun trials reproducibly (default: at random)")

    ck = sub.add_parser("check", help="validate a rule pack, its calibration on a scenario, "
                        "or a scenario's contract")
    ck.add_argument("rules", nargs="?", default=None, metavar="RULEPACK",
                    help="a rule pack (.pl); alone: validate it and list its vocabulary")
    ck.add_argument("--scenario", default=None, help="with RULEPACK: its calibration on this "
                    "scenario; without: the scenario contract")
    ck.add_argument("--episodes", type=_count(MOST_EPISODES), default=None,
                    help="random-policy episodes (default 100; the contract: 10)")
    ck.add_argument("--policy", default="random", choices=["random"],
                    help="the rollout policy (seeded; default random)")
    ck.add_argument("--seed", type=int, default=0, help="rollout seed (default 0)")
    ck.add_argument("--density", type=float, default=None, metavar="D",
                    help="the scenario at another value of its density parameter")
    ck.add_argument("--plot", default=None, metavar="PNG", help="reliability plot (default "
                    "RULEPACK.SCENARIO.reliability.png)")
    ck.add_argument("--trust-rules", action="store_true",
                    help="allow the rule pack to load code or files")
    ck.add_argument("--degrade", default=None, metavar="KIND:LEVEL",
                    help="with RULEPACK and --scenario: the calibration of the pack degraded so "
                    "(as `run --knowledge` degrades it), beside the pack's own skill")
    ck.add_argument("--record-fingerprint", action="store_true",
                    help="with --scenario: record its behaviour fingerprints (after bumping a "
                    "version) in dio_bench/check/fingerprints.json")

    nw = sub.add_parser("new", help="scaffold an installable plugin package: a scenario, a "
                        "method or a learner")
    nw.add_argument("name", help="its name: lowercase letters, digits, '-' (e.g. bridge)")
    nw.add_argument("--kind", default="scenario", choices=["scenario", "method", "algorithm"],
                    help="what the package adds (default scenario)")
    nw.add_argument("--dir", default=None, help="where to write it (default ./NAME)")

    rp = sub.add_parser("replay", help="render a stored trial's policy (GIF, with the "
                        "oracle's label probabilities on every frame)")
    rp.add_argument("trial_id", metavar="TRIAL_ID", help="a trial id (or a unique prefix)")
    rp.add_argument("--results", default=None, help="SQLite store (default $DIO_BENCH_RESULTS "
                    "or ./dio-results.sqlite)")
    rp.add_argument("--out", default="episode.gif", help="GIF to write (default episode.gif)")
    rp.add_argument("--episodes", type=_count(MOST_EPISODES), default=1,
                    help="deployment episodes (default 1)")
    rp.add_argument("--trust-rules", action="store_true",
                    help="allow the trial's rule pack to load code or files (never taken from "
                    "the store)")
    rp.add_argument("--trust-models", action="store_true",
                    help="load the model with SB3's own loader, which runs the code a model "
                    "file may carry (default: the policy's weights only)")
    rp.add_argument("--max-steps", type=_count(MOST_FRAMES), default=500,
                    help="steps drawn per episode at most (default 500)")

    pa = sub.add_parser("paper", help="the paper's experiment under the protocol, resumable, "
                        "and paper/REPORT.md from the export")
    pa.add_argument("--budget", default="full", help="smoke | nightly | full (default full)")
    pa.add_argument("--seeds", type=_count(MOST_SEEDS), default=None,
                    help="seeds per arm (default: budget's)")
    pa.add_argument("--results", default=None, help="SQLite store (default $DIO_BENCH_RESULTS "
                    "or ./dio-results.sqlite)")
    pa.add_argument("--export", default=None, metavar="CSV",
                    help="the export it grows and reports from (default leaderboards/trials.csv "
                    "at the full budget, paper/BUDGET/trials.csv at any other)")
    pa.add_argument("--out", default=None, help="where REPORT.md and figures/ go (default paper "
                    "at the full budget, paper/BUDGET at any other)")
    pa.add_argument("--report-only", action="store_true",
                    help="train nothing: regenerate the report from the export")
    pa.add_argument("--only", nargs="+", default=None, metavar="SCENARIO",
                    help="run (or --dry-run) only these scenarios' part of the plan; the report "
                    "still covers the whole plan")
    pa.add_argument("--workers", type=_count(MOST_WORKERS), default=None,
                    help="parallel trials (default: cores)")
    pa.add_argument("--no-progress", action="store_true", help="no progress display")
    pa.add_argument("--dry-run", action="store_true",
                    help="print planned, done and pending trials and the time left; train nothing")

    ni = sub.add_parser("nightly", help="every family at the nightly budget on a fresh store, "
                        "checked against the committed nightly leaderboard and benchmarks")
    ni.add_argument("--out", default="nightly", help="a new or empty directory (default nightly)")
    ni.add_argument("--baseline", default="leaderboards/nightly",
                    help="the committed nightly leaderboard (default leaderboards/nightly)")
    ni.add_argument("--bench-baseline", default="benchmarks/baseline/oracle",
                    help="the committed oracle benchmarks: a directory of pytest-benchmark "
                    "JSONs, one per processor, or one such JSON (default "
                    "benchmarks/baseline/oracle)")
    ni.add_argument("--only", choices=["runs", "bench"], default=None,
                    help="only the scenario runs, or only the oracle benchmarks")
    ni.add_argument("--update-baseline", action="store_true",
                    help="record tonight's results and benchmarks as the baselines")
    ni.add_argument("--workers", type=_count(MOST_WORKERS), default=None,
                    help="parallel trials (default: cores)")
    ni.add_argument("--no-progress", action="store_true", help="no progress display")

    b = sub.add_parser("bench", help="oracle engine speed, or training frames/s at alpha 0 vs 1")
    b.add_argument("--training", metavar="SCENARIO", default=None)
    b.add_argument("--frames", type=_count(MOST_FRAMES), default=None,
                   help="frames per training measurement (default: 4 smoke budgets' frames, "
                   "at most 32,768)")
    b.add_argument("--states", type=_count(MOST_EPISODES), default=4096,
                   help="states per engine measurement")
    b.add_argument("--rules", metavar="PACK", default=None,
                   help="measure this rule pack (with --scenario: on its states) instead of "
                   "the shipped ones; the table says which path the compiled engine took")
    b.add_argument("--scenario", default=None,
                   help="with --rules: the scenario whose random rollouts give the states")
    return p


def cmd_list(args) -> int:
    from dio_bench import experiments
    from dio_bench.scenarios import families

    for family, scenarios in sorted(families().items()):
        print(f"{family}")
        for s in scenarios:
            budgets = "; ".join(f"{n}: {b.frames:,} frames × {b.seeds} seeds, {b.deploy_episodes} "
                                f"deploy eps" for n, b in experiments.budgets(s).items())
            params = ", ".join(f"{k}={v}" for k, v in s.params.items())
            print(f"  {s.name:<26} {params}  S={s.S:g}  rules={s.rules.name}  v{s.version}")
            print(f"  {'':<26} {s.description}")
            print(f"  {'':<26} budgets: {budgets}")
    from importlib import resources

    packs = sorted(p.name for p in resources.files("dio_bench.rules").iterdir()
                   if p.name.endswith(".pl"))
    print(f"rule packs: {', '.join(packs)}")
    from dio_bench import algorithms, methods
    from dio_bench.plugins import first_line

    print("methods (name, from, what):")
    for name, m in methods.registry().items():
        print(f"  {name:<15} {str(methods.source(name)):<18} {first_line(m)}")
    print("algorithms (name, from, hyperparameter table):")
    for name, a in algorithms.registry().items():
        print(f"  {name:<15} {str(algorithms.source(name)):<18} {a.table_package}/{name}.yml")
    print("experiments (dio-bench run NAME; dio_bench/experiments/experiments.yml):")
    for name in experiments.names():
        print(f"  {name:<12} {experiments.experiment(name).get('about', '')}")
    return 0


def _frame(store, export: str | None, ids: set[str] | None = None):
    """Export rows of the finished trials (``ids``: only those), from a store and an export."""
    from dio_bench import export as export_mod

    rows = {}
    if export is not None and Path(export).exists():
        df = export_mod.read(export)
        rows.update({r["trial_id"]: r for r in df.to_dict("records")})
    if store is not None:
        rows.update({r["trial_id"]: r for r in export_mod.stored_rows(store)})
    if ids is not None:
        rows = {k: v for k, v in rows.items() if k in ids}
    return export_mod.frame(rows.values())


def _dry_run(specs, results: str | None, export: str | None, workers: int | None) -> int:
    """Print what a plan still needs, priced from the finished trials; create nothing. A
    trial is done when a finished trial has its id (its identity here, versions included)."""
    from dio_bench.experiments.estimate import estimate, format_estimate
    from dio_bench.harness.executors import available_cores
    from dio_bench.store import Store, default_path

    path = Path(results) if results is not None else default_path()
    store = Store(path, create=False) if path.exists() else None
    # every finished trial prices the pending ones, not only this plan's
    finished = _frame(store, export)
    ids = set(finished["trial_id"]) if not finished.empty else set()
    lines = estimate(specs, finished, lambda s: s.trial_id in ids)
    print(format_estimate(lines, workers or available_cores()))
    return 0


def cmd_run(args) -> int:
    # only what validates the arguments before the plan: a wrong flag is answered in about a
    # second, not after importing torch, stable-baselines3 and scipy (several seconds)
    from dio_bench import experiments
    from dio_bench.algorithms import parse_overrides

    _check_workers(args.workers)
    if args.tensorboard is not None:
        try:
            import tensorboard  # noqa: F401 - SB3 logs through it
        except ImportError:
            raise DioError("--tensorboard needs the tensorboard package: "
                           "pip install 'dio-bench[tensorboard]'") from None
    if args.scenario in experiments.names():
        specs = _experiment_specs(args)
    else:
        alphas = args.alphas
        if alphas is not None and "paper" in alphas:
            if len(alphas) > 1:
                raise DioError("--alphas paper is a preset: give it alone")
            alphas = experiments.PAPER_ALPHAS
        specs = experiments.plan(
            args.scenario, alphas=alphas, betas=args.betas, methods=args.methods or ["dio"],
            algos=args.algo or ["ppo"], seeds=args.seeds,
            budget=args.budget or experiments.DEFAULT_BUDGET, frames=args.frames,
            deploy_episodes=args.deploy_episodes, densities=args.densities, rules=args.rules,
            engine=args.engine, hyperparams=parse_overrides(args.hyperparams),
            trusted_rules=args.trust_rules, taus=args.tau, knowledge=args.knowledge)
    if args.dry_run:
        return _dry_run(specs, args.results, args.export, args.workers)
    from dio_bench.harness.executors import run_sweep
    from dio_bench.report.publish import page, page_path, write_page
    from dio_bench.store import Store

    store = Store(args.results)
    sweep = run_sweep(store, specs, progress=not args.no_progress, export=args.export,
                      tensorboard=args.tensorboard, executor=args.executor,
                      workers=args.workers, address=args.address)
    print(f"{len(specs)} trials: {len(specs) - sweep.skipped} run, "
          f"{sweep.skipped - sweep.elsewhere} already in {store.path}"
          + (f" or {args.export}" if args.export else "")
          + (f", {sweep.elsewhere} left to another run into the same store (run again once "
             "it ends to get them)" if sweep.elsewhere else ""), file=sys.stderr)
    df = _frame(store, args.export, {s.trial_id for s in specs})
    out = Path(args.leaderboards)
    for (name, budget), g in df.groupby(["name", "budget"], sort=True):
        text, _ = page(f"{name} — {budget} budget", g)
        path = page_path(out, name, budget, "md")
        try:
            kept = write_page(path, text, len(g))
        except OSError as err:
            raise DioError(f"cannot write the page {path}: {err.strerror}; the run's "
                           f"{len(df)} finished trials are kept in {store.path}") from None
        if kept is not None:
            print(f"kept {path}: it reports {kept} trials, this run {len(g)}; "
                  "write this run's page elsewhere with --leaderboards DIR, or regenerate the "
                  "page from every trial with `dio-bench leaderboard`", file=sys.stderr)
        print(text)
    if sweep.failed:
        for row in sweep.failed:
            print(f"failed: {row['scenario']} {row['method']} α={row['alpha']:g} "
                  f"seed={row['seed']}: {row['error']}", file=sys.stderr)
        print(f"{len(sweep.failed)} trial(s) failed; run the same command again to retry them",
              file=sys.stderr)
        return 1
    return 0


#: run flags that shape a grid: an experiment declares its own
_GRID_FLAGS = ("betas", "alphas", "methods", "tau", "algo", "frames", "deploy_episodes",
               "densities", "rules", "knowledge")


def _experiment_specs(args):
    """The trials of ``dio-bench run EXPERIMENT`` (its own arms; --budget and --seeds apply)."""
    from dio_bench import experiments
    from dio_bench.harness.plan import specify

    given = [f for f in _GRID_FLAGS if getattr(args, f) is not None] + (
        ["hyperparams"] if args.hyperparams else [])
    if given:
        raise DioError(f"--{given[0].replace('_', '-')} does not apply to an experiment "
                       f"({args.scenario!r} declares its own grid: "
                       "dio_bench/experiments/experiments.yml)")
    cells = experiments.cells(args.scenario, args.budget, args.seeds)
    return specify(cells, engine=args.engine, trusted_rules=args.trust_rules)


def cmd_export(args) -> int:
    from dio_bench import export as export_mod
    from dio_bench.store import Store

    df = _frame(Store(args.results, create=False), None)
    try:
        export_mod.atomic_write(Path(args.out), export_mod.to_text(df))
    except OSError as err:
        raise DioError(f"cannot write export {args.out}: {err.strerror}") from None
    print(f"{len(df)} trials -> {args.out}")
    return 0


def cmd_leaderboard(args) -> int:
    from dio_bench.report.publish import publish
    from dio_bench.store import Store

    if args.source is not None:
        from dio_bench.submission import gather

        df = gather(args.source)  # a missing file is an error, not an empty export
    else:
        df = _frame(Store(args.results, create=False), None)
    try:
        paths = publish(df, Path(args.out), figures=not args.no_figures)
    except OSError as err:
        raise DioError(f"cannot write leaderboards to {args.out}: {err.strerror}") from None
    for path in paths:
        print(path)
    return 0


def cmd_site(args) -> int:
    from dio_bench.report.site import build
    from dio_bench.submission import gather

    # an explicit --from replaces the default rather than adding to it
    sources = args.source[1:] if len(args.source) > 1 else args.source
    df = gather(sources)
    try:
        pages = build(df, Path(args.out), figures=not args.no_figures)
    except OSError as err:
        raise DioError(f"cannot write the site to {args.out}: {err.strerror}") from None
    print(f"{len(pages)} pages -> {Path(args.out) / 'index.html'}")
    return 0


def cmd_submit(args) -> int:
    from dio_bench.submission import ROWS, submit

    out = submit(args.export, args.out)
    print(f"bundled into {out}: verify with dio-bench verify {out}; merge with "
          f"dio-bench leaderboard --from leaderboards/trials.csv --from {out / ROWS}")
    return 0


def cmd_verify(args) -> int:
    from dio_bench.submission import VERIFICATION, verify

    passed = verify(args.bundle, args.trials, args.seed)
    print(f"{'verified' if passed else 'NOT verified'}: {args.bundle} "
          f"({Path(args.bundle) / VERIFICATION})")
    return 0 if passed else 1


def cmd_bench(args) -> int:
    from dio_bench.bench import bench_engines, bench_pack, bench_training

    if (args.rules is None) != (args.scenario is None):
        raise DioError("bench: --rules and --scenario go together (a pack, and the scenario "
                       "whose states it answers)")
    if args.rules:
        print(bench_pack(args.rules, args.scenario, args.states))
    elif args.training:
        print(bench_training(args.training, args.frames,
                             progress=lambda line: print(f"... {line}", file=sys.stderr,
                                                         flush=True)))
    else:
        print(bench_engines(args.states))
    return 0


def paper_paths(budget: str, export: str | None, out: str | None) -> tuple[str, Path]:
    """The export and report directory of ``dio-bench paper`` at ``budget``.

    Only the full budget defaults to the committed ``leaderboards/trials.csv`` and ``paper/``:
    a smoke run in a checkout (the way a new user tries the command) must neither append its
    rows to the committed export nor overwrite the committed report and figures.
    """
    if budget == "full":
        return export or "leaderboards/trials.csv", Path(out or "paper")
    return export or f"paper/{budget}/trials.csv", Path(out or f"paper/{budget}")


def cmd_paper(args) -> int:
    from dio_bench import experiments
    from dio_bench.export import atomic_write
    from dio_bench.harness.executors import run_sweep
    from dio_bench.harness.plan import row_key, specify
    from dio_bench.report.paper import figures, report
    from dio_bench.store import Store

    _check_workers(args.workers)
    export, out = paper_paths(args.budget, args.export, args.out)
    cells = experiments.cells("paper", args.budget, args.seeds)
    todo = cells
    if args.only:
        names = sorted({c.scenario.name for c in cells})
        unknown = [n for n in args.only if n not in names]
        if unknown:
            raise DioError(f"--only: {unknown[0]!r} is not in the paper's plan "
                           f"(its scenarios: {', '.join(names)})")
        todo = [c for c in cells if c.scenario.name in args.only]
    if args.dry_run:
        return _dry_run(specify(todo), args.results, export, args.workers)
    failed = []
    if not args.report_only:
        failed = run_sweep(Store(args.results), specify(todo), progress=not args.no_progress,
                           export=export, workers=args.workers).failed
    # the report reads the export's rows of the plan's cells: what is installed here (and so
    # the trial ids a sweep here would give) does not change what it reports
    df = _frame(None, export)
    keys = {c.key() for c in cells}
    if not df.empty:
        df = df[[row_key(r) in keys for r in df.to_dict("records")]].reset_index(drop=True)
    try:
        figs = figures(df, args.budget, out / "figures")
        atomic_write(out / "REPORT.md", report(df, args.budget, out / "figures", cells) + "\n")
    except OSError as err:
        raise DioError(f"cannot write the report to {out}: {err.strerror}") from None
    print(f"{len(df)} of {len(cells)} trials of the plan done -> {out / 'REPORT.md'} "
          f"({len(figs)} figures)")
    if failed:
        print(f"{len(failed)} trial(s) failed; run the same command again to retry them",
              file=sys.stderr)
        return 1
    return 0


def cmd_nightly(args) -> int:
    from dio_bench.nightly import nightly

    _check_workers(args.workers)
    found = nightly(args.out, baseline=args.baseline, bench_baseline=args.bench_baseline,
                    workers=args.workers, only=args.only, update_baseline=args.update_baseline,
                    progress=not args.no_progress)
    for line in found.notes:
        print(f"nightly: {line}")
    for line in found.problems:
        print(f"nightly: REGRESSION: {line}")
    print(f"nightly: {'FAILED, ' + str(len(found.problems)) + ' regression(s)' if found.problems else 'passed'}")
    return 1 if found.problems else 0


def cmd_check(args) -> int:
    from dio_bench import check
    from dio_bench.oracle.rulepack import RulePack
    from dio_bench.scenarios import get

    if args.rules is None and args.scenario is None:
        raise DioError("check needs a RULEPACK, a --scenario, or both")
    if args.record_fingerprint:
        if args.scenario is None or args.rules is not None or args.density is not None:
            raise DioError("--record-fingerprint takes a --scenario alone")
        from dio_bench.check import fingerprint

        get(args.scenario)
        entry = fingerprint.write([args.scenario])[args.scenario]
        print(f"recorded {args.scenario} v{entry['version']}: {entry['env']}"
              + "".join(f", {m} v{e['version']}: {e['hash']}" for m, e in entry["methods"].items())
              + f" -> {fingerprint.FILE}")
        return 0
    if args.episodes is not None and args.episodes < 1:
        raise DioError(f"--episodes must be >= 1, got {args.episodes}")
    if args.plot is not None and (args.rules is None or args.scenario is None):
        raise DioError("--plot needs a RULEPACK and a --scenario (it plots the calibration)")
    knowledge = None
    if args.degrade is not None:
        from dio_bench.knowledge import Degradation

        if args.rules is None or args.scenario is None:
            raise DioError("--degrade needs a RULEPACK and a --scenario (it measures the "
                           "degraded pack's calibration there)")
        knowledge = Degradation.parse(args.degrade)
    scenario = get(args.scenario) if args.scenario is not None else None
    if args.density is not None:
        if scenario is None:
            raise DioError("--density needs a --scenario")
        scenario = _at_density(scenario, args.density)
    if args.rules is None:
        results = check.contract(scenario, episodes=args.episodes or 10, seed=args.seed)
        print(check.format_contract(scenario.name, results))
        return 0 if all(ok for _, ok, _ in results) else 1
    pack = RulePack.from_file(args.rules, trusted=args.trust_rules)
    if args.scenario is None:
        print(check.describe_pack(pack))
        return 0
    report = check.calibration(args.rules, scenario, episodes=args.episodes or 100,
                               seed=args.seed, trusted=args.trust_rules, knowledge=knowledge)
    where = scenario.name
    if args.density is not None:
        where += f" at {scenario.density_param}={args.density:g}"
    name = args.rules if knowledge is None else f"{args.rules} degraded {knowledge}"
    print(check.format_report(report, name, args.policy, where))
    if knowledge is not None:
        print("\n" + check.skill_line(report, check.calibration(
            args.rules, scenario, episodes=args.episodes or 100, seed=args.seed,
            trusted=args.trust_rules), str(knowledge)))
    plot = args.plot or (f"{Path(args.rules).stem}.{scenario.name}"
                         + (f".{knowledge.kind}{knowledge.level}".replace("/", "-")
                            if knowledge is not None else "") + ".reliability.png")
    check.plot(report, plot, f"{Path(args.rules).name} on {where} "
               f"({report.rollout.steps:,} random steps)")
    print(f"reliability plot: {plot}")
    return 0 if report.ok else 1


def _at_density(scenario, density: float):
    lo, hi = scenario.density_range
    if not lo <= density <= hi:
        raise DioError(f"--density {density:g} is outside {scenario.family}'s range "
                       f"[{lo:g}, {hi:g}] of {scenario.density_param}")
    return scenario.with_params(**{scenario.density_param: density})


def cmd_new(args) -> int:
    from dio_bench.scaffold import scaffold

    root = scaffold(args.name, args.dir, args.kind)
    print(f"scaffolded {root}: pip install -e {root} && pytest {root}")
    return 0


def cmd_replay(args) -> int:
    from dio_bench.replay import replay

    out = replay(args.trial_id, args.results, args.out, episodes=args.episodes,
                 trust_rules=args.trust_rules, trust_models=args.trust_models,
                 max_steps=args.max_steps)
    print(f"{out.frames} frames of {out.episodes} episode(s) ({', '.join(out.outcomes)}) "
          f"-> {out.path}")
    return 0


COMMANDS = {"list": cmd_list, "run": cmd_run, "export": cmd_export,
            "leaderboard": cmd_leaderboard, "site": cmd_site, "bench": cmd_bench,
            "check": cmd_check,
            "nightly": cmd_nightly, "paper": cmd_paper, "new": cmd_new, "replay": cmd_replay,
            "submit": cmd_submit, "verify": cmd_verify}


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except DioError as err:
        print(f"dio-bench: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # e.g. `dio-bench list | head`: the reader left, nothing to say
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("dio-bench: interrupted; finished trials are in the store, run again to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
