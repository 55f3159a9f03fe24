"""The nightly: every family at its ``nightly`` budget on a fresh store, then two regression
checks against what is committed.

- **Speed**: the oracle benchmarks (``benchmarks/test_oracle_speed.py``) through
  pytest-benchmark's ``--benchmark-compare-fail`` against the baseline in
  ``benchmarks/baseline/oracle/`` that was recorded on this machine's processor (one JSON per
  processor: another processor's medians are not compared).
- **Results**: each arm's mean deployment success and training failure rate against the
  committed nightly leaderboard's export (``leaderboards/nightly/trials.csv``), within
  :data:`TOLERANCE`.

A nightly never reuses results: its store and export start empty, so a change to the code
cannot hide behind trials run before it. ``--update-baseline`` makes this night's results and
benchmarks the committed baseline (review the diff before committing it).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from dio_bench.errors import DioError
from dio_bench.names import ARM as ARM_IN_SECTION
from dio_bench.names import SECTION

BASELINE = Path("leaderboards/nightly")
BENCH_BASELINE = Path("benchmarks/baseline/oracle")
#: a baseline larger than this is no pytest-benchmark JSON of ours (theirs hold no raw rounds)
BENCH_BASELINE_MAX_BYTES = 16 << 20
BENCHMARKS = "benchmarks/test_oracle_speed.py"
#: the oracle benchmarks of the speed check (the reference engine and the soak are too slow)
BENCH_SELECT = "compiled_query or compiled_batch64"
#: a benchmark whose median is more than this much slower than the baseline's fails
BENCH_FAIL = "median:100%"
#: how far an arm's mean over seeds may move (either way) from the committed nightly's
TOLERANCE = {"deploy_success": 0.15, "train_failure_rate": 0.10}
#: what identifies an arm across nights: the leaderboards' arm key (trial ids change with the
#: versions; arms do not)
ARM = [*SECTION, *ARM_IN_SECTION]
#: the environment variable of the slowed-oracle test hook (seconds added to every query)
SLOW_ORACLE = "DIO_BENCH_SLOW_ORACLE"


@dataclass
class Outcome:
    """What a nightly found: problems fail it, notes do not."""

    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def arm_means(df: pd.DataFrame) -> pd.DataFrame:
    """Per arm: seeds, mean deployment success and mean training failure rate."""
    df = df.assign(tau=df["tau"].fillna(-1.0),
                   train_failure_rate=df["train_failure"] / df["train_episodes"].clip(lower=1))
    return df.groupby(ARM, dropna=False).agg(
        n=("seed", "size"), deploy_success=("deploy_success", "mean"),
        train_failure_rate=("train_failure_rate", "mean"))


def compare_results(current: pd.DataFrame, baseline: pd.DataFrame,
                    tolerance: dict[str, float] = TOLERANCE) -> Outcome:
    """Arms of ``current`` against the same arms of ``baseline`` (both export frames)."""
    out = Outcome()
    now, then = arm_means(current), arm_means(baseline)
    for arm in then.index:
        label = _label(arm)
        if arm not in now.index:
            out.problems.append(f"{label}: in the baseline, not run tonight")
            continue
        for metric, tol in tolerance.items():
            a, b = float(now.at[arm, metric]), float(then.at[arm, metric])
            if abs(a - b) > tol:
                out.problems.append(f"{label}: {metric} {a:.3f} vs baseline {b:.3f} "
                                    f"(tolerance ±{tol:g})")
    for arm in now.index.difference(then.index):
        out.notes.append(f"{_label(arm)}: new arm, not in the baseline")
    same = set(current["trial_id"]) & set(baseline["trial_id"])
    if same:
        cols = ["trial_id", "deploy_success", "train_failure", "train_episodes"]
        a = current[current["trial_id"].isin(same)][cols].set_index("trial_id").sort_index()
        b = baseline[baseline["trial_id"].isin(same)][cols].set_index("trial_id").sort_index()
        exact = int((a == b).all(axis=1).sum())
        out.notes.append(f"{exact} of {len(same)} trials with the baseline's id reproduced its "
                         "numbers exactly (others differ by platform arithmetic)")
    return out


def _label(arm) -> str:
    a = dict(zip(ARM, arm))
    weight = f"τ={a['tau']:g}" if a["tau"] >= 0 else f"α={a['alpha']:g}"
    return f"{a['name']} {a['algo']} {a['method']} {weight}"


def this_cpu() -> str:
    """This machine's processor as pytest-benchmark records it (py-cpuinfo's ``brand_raw``)."""
    try:
        import cpuinfo
    except ImportError:
        raise DioError("nightly: the oracle benchmarks need the test extra: "
                       "pip install 'dio-bench[test]'") from None
    return str(cpuinfo.get_cpu_info().get("brand_raw", "unknown"))


def baseline_cpu(path: Path) -> str:
    """The processor a pytest-benchmark JSON was recorded on; a file that is not one is a
    one-line error naming it."""
    try:
        if path.stat().st_size > BENCH_BASELINE_MAX_BYTES:
            raise DioError(f"nightly: {path} is not a pytest-benchmark JSON of ours (over "
                           f"{BENCH_BASELINE_MAX_BYTES >> 20} MiB)")
        data = json.loads(path.read_text())
        return str(data["machine_info"]["cpu"].get("brand_raw", "unknown"))
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise DioError(f"nightly: {path} is not a pytest-benchmark JSON with machine_info "
                       f"({type(err).__name__})") from None


def baselines(path: Path) -> dict[Path, str]:
    """The benchmark baselines at ``path`` (one JSON, or a directory of them: one per
    processor), each with the processor it was recorded on."""
    files = [path] if path.is_file() else sorted(path.glob("*.json")) if path.is_dir() else []
    return {f: baseline_cpu(f) for f in files}


def baseline_for(path: Path, cpu: str) -> Path | None:
    """The baseline at ``path`` recorded on processor ``cpu``; None when there is none."""
    return next((f for f, recorded in baselines(path).items() if recorded == cpu), None)


def baseline_target(path: Path, cpu: str) -> Path:
    """Where ``--update-baseline`` records processor ``cpu``'s benchmarks: ``path`` itself when
    it names a JSON file, else that processor's file in the directory ``path`` (the one already
    recorded on it, or a new one named after it)."""
    if path.suffix == ".json":
        return path
    slug = re.sub(r"[^a-z0-9]+", "-", cpu.lower()).strip("-") or "unknown"
    return baseline_for(path, cpu) or path / f"{slug}.json"


def run_benchmarks(out: Path, baseline: Path, *, update: bool) -> Outcome:
    """The oracle benchmarks, compared with (or, ``update``: recorded as) this processor's
    baseline at ``baseline`` (a pytest-benchmark JSON, or a directory of them)."""
    from dio_bench import export as export_mod

    result = Outcome()
    if not Path(BENCHMARKS).is_file():
        raise DioError(f"nightly: {BENCHMARKS} not found; run the nightly from a dio-bench "
                       "checkout")
    json_out = out / "benchmarks.json"
    cmd = [sys.executable, "-m", "pytest", BENCHMARKS, "-k", BENCH_SELECT, "-q", "-p",
           "no:cacheprovider", "--benchmark-only", f"--benchmark-json={json_out}",
           "-o", "addopts=--import-mode=importlib"]
    ours = this_cpu()
    if update:
        baseline = baseline_target(baseline, ours)
    else:
        mine = baseline_for(baseline, ours)
        if mine is None:
            recorded = baselines(baseline)
            if not recorded:
                raise DioError(f"nightly: no benchmark baseline at {baseline} (record one with "
                               "dio-bench nightly --only bench --update-baseline)")
            # another processor's medians say nothing about this code's speed: measured here,
            # the Xeon's baseline reads as a 3-4x "regression" on an AMD EPYC
            theirs = ", ".join(sorted({repr(cpu) for cpu in recorded.values()}))
            result.problems.append(
                f"oracle benchmarks not compared: {baseline} holds no baseline recorded on this "
                f"machine's processor, {ours!r} (only {theirs}; a speed baseline belongs to its "
                "machine: record this one's with dio-bench nightly --only bench "
                "--update-baseline)")
            return result
        baseline = mine
        cmd += [f"--benchmark-compare={baseline}", f"--benchmark-compare-fail={BENCH_FAIL}"]
    # the benchmarks get a pytest of their own: pytest-benchmark disables itself (and then
    # refuses --benchmark-only) in a process that inherits an xdist worker's environment
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST_")}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    (out / "benchmarks.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        failed = [line.strip() for line in (proc.stdout + proc.stderr).splitlines()
                  if "has failed" in line]
        result.problems += failed or [f"oracle benchmarks exited {proc.returncode} (see "
                                      f"{out / 'benchmarks.log'})"]
    elif update:
        data = json.loads(json_out.read_text())
        for bench in data["benchmarks"]:  # the rounds' raw times: megabytes nothing compares
            bench["stats"].pop("data", None)
        baseline.parent.mkdir(parents=True, exist_ok=True)
        export_mod.atomic_write(baseline, json.dumps(data, indent=1) + "\n")
        result.notes.append(f"benchmark baseline recorded for {ours!r}: {baseline}")
    else:
        result.notes.append(f"oracle benchmarks within {BENCH_FAIL} of {baseline}")
    return result


def run_scenarios(out: Path, *, workers: int | None, progress: bool) -> pd.DataFrame:
    """Every family's representative at its nightly budget into a fresh store and export."""
    from dio_bench import export as export_mod
    from dio_bench import experiments
    from dio_bench.harness.executors import run_sweep
    from dio_bench.harness.plan import specify
    from dio_bench.store import Store

    store = Store(out / "results.sqlite")
    failed = []
    # the `nightly` experiment, one family after the other (its cells are seed-major across
    # families; a family at a time keeps each family's trials together in the log)
    cells = experiments.cells("nightly")
    for scenario in dict.fromkeys(c.scenario.name for c in cells):
        specs = specify([c for c in cells if c.scenario.name == scenario])
        failed += run_sweep(store, specs, progress=progress, export=out / "trials.csv",
                            workers=workers).failed
    if failed:
        raise DioError(f"nightly: {len(failed)} trial(s) failed, first: {failed[0]['error']}")
    return export_mod.read(out / "trials.csv")


def nightly(out: str | Path = "nightly", *, baseline: str | Path = BASELINE,
            bench_baseline: str | Path = BENCH_BASELINE, workers: int | None = None,
            only: str | None = None, update_baseline: bool = False,
            progress: bool = True) -> Outcome:
    """Run the nightly into ``out`` (which must be new or empty) and check it."""
    from dio_bench import export as export_mod
    from dio_bench.report.publish import publish

    out, baseline, bench_baseline = Path(out), Path(baseline), Path(bench_baseline)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DioError(f"nightly: {out} is not an empty directory; a nightly starts from a "
                       "fresh store (remove it or pass another --out)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DioError(f"nightly: cannot create {out}: {err.strerror}") from None
    result = Outcome()
    t0 = time.perf_counter()
    if only in (None, "runs"):
        df = run_scenarios(out, workers=workers, progress=progress)
        publish(df, out / "leaderboards")
        result.notes.append(f"{len(df)} trials of {df['name'].nunique()} scenarios in "
                            f"{(time.perf_counter() - t0) / 60:.1f} min -> {out / 'leaderboards'}")
        committed = baseline / "trials.csv"
        if update_baseline:
            baseline.mkdir(parents=True, exist_ok=True)
            export_mod.atomic_write(committed, export_mod.to_text(df))
            publish(df, baseline)
            result.notes.append(f"nightly baseline recorded: {baseline}")
        elif committed.is_file():
            found = compare_results(df, export_mod.read(committed))
            result.problems += found.problems
            result.notes += found.notes
        else:
            result.problems.append(f"no committed nightly leaderboard at {committed} (record "
                                   "one with --update-baseline)")
    if only in (None, "bench"):
        found = run_benchmarks(out, bench_baseline, update=update_baseline)
        result.problems += found.problems
        result.notes += found.notes
    result.notes.append(f"nightly took {(time.perf_counter() - t0) / 60:.1f} min")
    if os.environ.get(SLOW_ORACLE):
        result.notes.append(f"{SLOW_ORACLE}={os.environ[SLOW_ORACLE]} was set: the oracle "
                            "benchmarks ran slowed on purpose")
    return result
