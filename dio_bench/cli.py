"""The ``dio-bench`` command line: it only composes plan -> executor -> store -> report."""

from __future__ import annotations

import argparse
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


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="dio-bench", description="Benchmark Domain Informed Oracles (ProbLog reward "
                "shaping) across scenarios, seeds and alphas.")
    p.add_argument("--version", action="version", version=f"dio-bench {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("list", help="scenarios, densities, rule packs and budgets")

    r = sub.add_parser("run", help="train and deploy a scenario's trials, print its leaderboard")
    r.add_argument("scenario", help="a scenario name (dio-bench list) or a family name")
    r.add_argument("--alphas", type=float, nargs="+", default=None, metavar="A",
                   help="DIO weights (default: the paper's 0 0.5 1 3 9)")
    r.add_argument("--seeds", type=int, default=None, help="seeds per setting (default: budget's)")
    r.add_argument("--budget", default="nightly", help="smoke | nightly | full (default nightly)")
    r.add_argument("--frames", type=int, default=None, help="override the budget's frames/trial")
    r.add_argument("--deploy-episodes", type=int, default=None, help="override deployment episodes")
    r.add_argument("--densities", type=float, nargs="+", default=None, metavar="D",
                   help="sweep the scenario's density parameter")
    r.add_argument("--rules", default=None, help="use another rule pack (.pl)")
    r.add_argument("--engine", default="compiled", choices=["compiled", "reference"],
                   help="oracle engine (same answers; reference is slow)")
    r.add_argument("--workers", type=int, default=None, help="parallel trials (default: cores)")
    r.add_argument("--executor", default="local", choices=["local", "ray"])
    r.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    r.add_argument("--results", default=None, help="SQLite store (default $DIO_BENCH_RESULTS "
                   "or ./dio-results.sqlite)")
    r.add_argument("--leaderboards", default="leaderboards", help="where tables are written")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")

    lb = sub.add_parser("leaderboard", help="regenerate leaderboards (tables, figures) from a store")
    lb.add_argument("--results", default=None)
    lb.add_argument("--out", default="leaderboards")
    lb.add_argument("--no-figures", action="store_true")

    b = sub.add_parser("bench", help="oracle engine speed, or training frames/s at alpha 0 vs 1")
    b.add_argument("--training", metavar="SCENARIO", default=None)
    b.add_argument("--frames", type=int, default=32_768, help="frames per training measurement")
    b.add_argument("--states", type=int, default=4096, help="states per engine measurement")
    return p


def cmd_list(args) -> int:
    from dio_bench.scenarios import families

    for family, scenarios in sorted(families().items()):
        print(f"{family}")
        for s in scenarios:
            budgets = "; ".join(f"{n}: {b.frames:,} frames × {b.seeds} seeds, {b.deploy_episodes} "
                                f"deploy eps" for n, b in s.budgets.items())
            params = ", ".join(f"{k}={v}" for k, v in s.params.items())
            print(f"  {s.name:<26} {params}  S={s.S:g}  rules={s.rules.name}")
            print(f"  {'':<26} {s.description}")
            print(f"  {'':<26} budgets: {budgets}")
    from importlib import resources

    packs = sorted(p.name for p in resources.files("dio_bench.rules").iterdir()
                   if p.name.endswith(".pl"))
    print(f"rule packs: {', '.join(packs)}")
    return 0


def _leaderboard_for(store, names: Sequence[str], budget: str, out_dir: Path) -> str:
    """Write and return the leaderboard of each named scenario at this budget."""
    from dio_bench.report.leaderboard import prepare, render, table, write_tables

    trials = prepare(store.trials(budget=budget))
    texts = []
    for name in names:
        sel = trials[trials["name"] == name] if not trials.empty else trials
        if sel.empty:
            continue
        rows = table(sel, store.episodes(list(sel["trial_id"])))
        title = f"{name} — {budget} budget"
        write_tables(rows, sel, out_dir, f"{name}.{budget}", title)
        texts.append(render(title, rows, sel))
    return "\n".join(texts)


def cmd_run(args) -> int:
    from dio_bench.harness.executors import Sweep
    from dio_bench.harness.plan import PAPER_ALPHAS, plan
    from dio_bench.harness.progress import Progress
    from dio_bench.store import Store

    if args.workers is not None and args.workers < 1:
        raise DioError(f"--workers must be >= 1, got {args.workers}")
    specs = plan(args.scenario, alphas=args.alphas if args.alphas is not None else PAPER_ALPHAS,
                 seeds=args.seeds, budget=args.budget, frames=args.frames,
                 deploy_episodes=args.deploy_episodes, densities=args.densities,
                 rules=args.rules, engine=args.engine)
    store = Store(args.results)
    progress = Progress(enabled=not args.no_progress)
    try:
        sweep = Sweep(store, specs, progress).run(args.executor, args.workers, args.address)
    finally:
        progress.close()
    print(f"{len(specs)} trials: {len(specs) - sweep.skipped} run, {sweep.skipped} already in "
          f"{store.path}", file=sys.stderr)
    from dio_bench.report.leaderboard import display_name

    names = sorted({display_name(s.scenario, s.params) for s in specs})
    print(_leaderboard_for(store, names, args.budget, Path(args.leaderboards)))
    if sweep.failed:
        for row in sweep.failed:
            print(f"failed: {row['scenario']} α={row['alpha']:g} seed={row['seed']}: {row['error']}",
                  file=sys.stderr)
        print(f"{len(sweep.failed)} trial(s) failed; run the same command again to retry them",
              file=sys.stderr)
        return 1
    return 0


def cmd_leaderboard(args) -> int:
    from dio_bench.report.publish import publish
    from dio_bench.store import Store

    store = Store(args.results, create=False)
    for path in publish(store, Path(args.out), figures=not args.no_figures):
        print(path)
    return 0


def cmd_bench(args) -> int:
    from dio_bench.bench import bench_engines, bench_training

    if args.training:
        print(bench_training(args.training, args.frames))
    else:
        print(bench_engines(args.states))
    return 0


COMMANDS = {"list": cmd_list, "run": cmd_run, "leaderboard": cmd_leaderboard, "bench": cmd_bench}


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
