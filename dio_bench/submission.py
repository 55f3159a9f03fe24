"""Submissions: trials run elsewhere, bundled so that anyone can check them and merge them.

``dio-bench submit --export FILE.csv --out DIR`` writes a bundle:

- ``rows.csv``: the trials' export rows, as ``leaderboards/trials.csv`` holds them;
- ``submission.json``: the manifest: per trial the spec that produced it (scenario, budget,
  rule pack and its identity record: everything a rerun needs) and the digest of its row;
  the CPU kernels, commits and library versions the rows were run with; and each plugin the
  rows use (package, version, the hash of what shapes its numbers, where it was installed
  from).

``dio-bench verify DIR [--trials K]`` checks it without trusting it: every row's id is the
hash of its identity record and its fields agree with it (:func:`dio_bench.export.parse`),
every row's numbers are the ones the manifest recorded, every plugin it names is installed
here at the same version and shaping hash; then it reruns K randomly chosen trials here and
compares them: exactly where this machine's CPU kernels and library versions are the row's
(a seed fixes a trial only on the same kernels, ``docs/reproducibility.md``), else within the
nightly's tolerances (:data:`dio_bench.nightly.TOLERANCE`). It records what it did in
``verification.json`` beside the bundle.

``dio-bench leaderboard --from trials.csv --from DIR/rows.csv`` merges the rows of a verified
bundle (:func:`gather`); they are marked external on the pages. Bundles are data from users:
reading one is bounded, runs no code, and a forged, duplicated or malformed row is a one-line
error naming it; a failed merge changes nothing.
"""

from __future__ import annotations

import json
import math
import random
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import pandas as pd

from dio_bench import export
from dio_bench.errors import DioError
from dio_bench.identity import digest

FORMAT = 1
MANIFEST = "submission.json"
ROWS = "rows.csv"
VERIFICATION = "verification.json"
#: the largest manifest or verification record read (a bundle of thousands of trials is a few MB)
MAX_JSON_BYTES = 64 * 2**20
#: what every submitted row must have measured
MEASURED = ("train_episodes", "train_failure", "deploy_success")
#: what an exact rerun need not reproduce: when and where it ran, and how fast
UNTIMED = set(export.PROVENANCE) | {"train_fps"}
#: columns that say what a trial is, not what it measured (checked through its identity)
DESCRIPTIVE = set(export.IDENTITY) | set(export.RECORD) | {"submission"}


def _plain(value: Any) -> Any:
    """A cell as canonical data: NaN and empty cells as None, numbers as floats."""
    if isinstance(value, np.generic):  # pandas gives numpy scalars
        value = value.item()
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    return str(value)


def row_digest(row: pd.Series) -> str:
    """The digest of a row's every cell (as read from an export)."""
    return digest({str(k): _plain(v) for k, v in row.items() if k != "submission"})


def _label(row: pd.Series) -> str:
    return f"trial {row['trial_id']} ({row['name']} {row['algo']} {row['method']} " \
           f"α={float(row['alpha']):g} seed {int(row['seed'])})"


def _installed_from(package: str) -> str | None:
    """Where a distribution was installed from (pip's ``direct_url.json``), if it says."""
    try:
        text = metadata.distribution(package).read_text("direct_url.json")
        return json.loads(text).get("url") if text else None
    except (metadata.PackageNotFoundError, ValueError, AttributeError):
        return None


def _parts(record: dict[str, Any]) -> list[tuple[str, str, dict[str, str] | None]]:
    """(kind, name, plugin identity or None) of a record's method and learner."""
    return [("method", record["method"]["name"], record["method"].get("plugin")),
            ("learner", record["learner"]["algo"], record["learner"].get("plugin"))]


def _plugins(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    found: dict[tuple, dict[str, Any]] = {}
    for record in records:
        for kind, name, plugin in _parts(record):
            if plugin:
                entry = {"kind": kind, "name": name, **plugin,
                         "source": _installed_from(plugin["package"])}
                found[(kind, name, plugin["package"], plugin["version"])] = entry
    return [found[k] for k in sorted(found)]


def submit(export_path: str | Path, out: str | Path) -> Path:
    """Bundle the rows of ``export_path`` into the new (or empty) directory ``out``."""
    from dio_bench import __version__

    df = export.read(export_path)
    if df.empty:
        raise DioError(f"{export_path}: no trials to submit")
    if "identity" not in df.columns or (df["identity"] == "").any():
        raise DioError(f"{export_path}: a row has no identity record (exported by an older "
                       "dio-bench): it cannot be verified")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DioError(f"{out} already exists and is not an empty directory")
    records = {r["trial_id"]: json.loads(r["identity"]) for _, r in df.iterrows()}
    manifest = {
        "format": FORMAT, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "dio_bench": __version__,
        "commits": sorted(set(df["commit"])), "cpu_kernels": sorted(set(df["cpu"])),
        "libraries": {lib: sorted({r["libraries"][lib] for r in records.values()
                                   if lib in r["libraries"]})
                      for lib in sorted({k for r in records.values() for k in r["libraries"]})},
        "plugins": _plugins(records.values()),
        "trials": {r["trial_id"]: {"scenario": r["scenario"], "budget": r["budget"],
                                   "rules": r["rules"], "identity": records[r["trial_id"]],
                                   "row": row_digest(r)}
                   for _, r in df.iterrows()},
    }
    try:
        out.mkdir(parents=True, exist_ok=True)
        export.atomic_write(out / ROWS, export.to_text(df))
        export.atomic_write(out / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    except OSError as err:
        raise DioError(f"cannot write the bundle into {out}: {err.strerror}") from None
    return out


def _json(path: Path, what: str) -> dict[str, Any]:
    try:
        if path.stat().st_size > MAX_JSON_BYTES:
            raise DioError(f"{path}: larger than a {what} can be ({MAX_JSON_BYTES >> 20} MB)")
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise DioError(f"{path.parent}: no {path.name}: not a dio-bench bundle") from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise DioError(f"{path}: not a readable {what} ({type(err).__name__})") from None
    if not isinstance(data, dict):
        raise DioError(f"{path}: not a {what} (not a JSON object)")
    return data


def bundle_digest(directory: Path) -> str:
    """The digest of a bundle's rows and manifest (what a verification vouches for)."""
    try:
        return digest([(directory / ROWS).read_bytes().hex(),
                       (directory / MANIFEST).read_bytes().hex()])
    except OSError as err:
        raise DioError(f"cannot read the bundle {directory}: {err.strerror}") from None


def load(directory: str | Path) -> tuple[dict[str, Any], pd.DataFrame]:
    """A bundle's manifest and rows, every row checked against its id and the manifest."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DioError(f"no bundle at {directory} (a directory with {ROWS} and {MANIFEST})")
    manifest = _json(directory / MANIFEST, "bundle manifest")
    if manifest.get("format") != FORMAT or not isinstance(manifest.get("trials"), dict):
        raise DioError(f"{directory / MANIFEST}: not a format-{FORMAT} bundle manifest")
    df = export.read(directory / ROWS)  # ids against identity records, fields, types, NaN
    trials = manifest["trials"]
    for _, row in df.iterrows():
        for col in MEASURED:
            if pd.isna(row[col]):
                raise DioError(f"{directory}: {_label(row)}: {col} is not a number")
        entry = trials.get(row["trial_id"])
        if not isinstance(entry, dict):
            raise DioError(f"{directory}: {_label(row)}: not in the manifest")
        if entry.get("row") != row_digest(row):
            raise DioError(f"{directory}: {_label(row)}: its cells are not the ones submitted "
                           "(the row was changed after dio-bench submit)")
        if not row["identity"] or entry.get("identity") != json.loads(row["identity"]):
            raise DioError(f"{directory}: {_label(row)}: its identity record is not the "
                           "manifest's")
        for key in ("scenario", "budget", "rules"):
            if str(entry.get(key)) != str(row[key]):
                raise DioError(f"{directory}: {_label(row)}: the manifest's {key} is "
                               f"{entry.get(key)!r}, the row's {row[key]!r}")
    missing = sorted(set(trials) - set(df["trial_id"]))
    if missing:
        raise DioError(f"{directory}: trial {missing[0][:40]} is in the manifest and has no row")
    return manifest, df


def _plugin_here(kind: str, name: str) -> dict[str, str] | None:
    from dio_bench import algorithms, methods, plugins

    registry = methods if kind == "method" else algorithms
    return plugins.identity(registry.get(name), registry.source(name))


def check_plugins(df: pd.DataFrame) -> None:
    """Every plugin the rows name is installed here, at the same version and shaping hash."""
    for _, row in df.iterrows():
        for kind, name, wanted in _parts(json.loads(row["identity"])):
            try:
                here = _plugin_here(kind, name)
            except DioError:
                here = None
            if wanted and here != wanted:
                have = (f"{here['package']} {here['version']} (shapes {here['shapes'][:12]})"
                        if here else "nothing of that name")
                raise DioError(f"{_label(row)}: its {kind} {name!r} is {wanted['package']} "
                               f"{wanted['version']} (shapes {wanted['shapes'][:12]}), and this "
                               f"machine has {have}: install it to verify")
            if not wanted and here is not None:
                raise DioError(f"{_label(row)}: its {kind} {name!r} is dio-bench's own, and here "
                               f"{name!r} comes from {here['package']}")


def rebuild(entry: dict[str, Any]):
    """The :class:`~dio_bench.harness.spec.TrialSpec` of a manifest entry, planned here."""
    from dio_bench import methods
    from dio_bench.harness.plan import Cell, specify
    from dio_bench.scenarios import setting

    record = entry["identity"]
    scenario = setting(entry["scenario"], record["env"]["params"])
    method = methods.get(record["method"]["name"])
    rules = method.rules(scenario, None)
    if (rules.name if rules is not None else "") != entry["rules"]:
        raise DioError(f"trial {entry['scenario']} {record['method']['name']}: it read the rule "
                       f"pack {entry['rules']!r}; here the method reads "
                       f"{rules.name if rules else 'none'!r}")
    cell = Cell(scenario=scenario, method=method.name, algo=record["learner"]["algo"],
                hyperparams=dict(record["learner"]["hyperparams"]), alpha=record["alpha"],
                seed=record["seed"], budget=entry["budget"], frames=record["frames"],
                deploy_episodes=record["deploy_episodes"], rules=rules, tau=record.get("tau"))
    return specify([cell])[0]


def _differences(a: dict[str, Any], b: dict[str, Any], where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b))
                for d in _differences(a.get(k), b.get(k), f"{where}.{k}" if where else k)]
    return [] if a == b else [where]


def compare(submitted: pd.Series, rerun: pd.Series, exact: bool) -> list[str]:
    """What a rerun does not reproduce of a submitted row: every measured cell where
    ``exact``, else the nightly's tolerances on deployment success and training failure rate."""
    from dio_bench.nightly import TOLERANCE

    if exact:
        cols = [c for c in submitted.index
                if c not in UNTIMED | DESCRIPTIVE and c in rerun.index]
        return [f"{c} {_plain(submitted[c])!r} vs rerun {_plain(rerun[c])!r}" for c in cols
                if _plain(submitted[c]) != _plain(rerun[c])]
    out = []
    for metric, tol in TOLERANCE.items():
        def value(r):
            return (r["train_failure"] / max(r["train_episodes"], 1)
                    if metric == "train_failure_rate" else r[metric])
        a, b = float(value(submitted)), float(value(rerun))
        if abs(a - b) > tol:
            out.append(f"{metric} {a:.3f} vs rerun {b:.3f} (tolerance ±{tol:g})")
    return out


def verify(directory: str | Path, trials: int = 1, seed: int | None = None,
           say=print) -> bool:
    """Check a bundle and rerun ``trials`` of its trials (random ones; ``seed`` picks them
    reproducibly); records the outcome in ``verification.json``. True when it passes."""
    from dio_bench import __version__
    from dio_bench.harness.spec import cpu_kernels
    from dio_bench.harness.trial import run_trial

    directory = Path(directory)
    manifest, df = load(directory)
    check_plugins(df)
    say(f"{len(df)} rows: every id is its identity record's hash, every row the one submitted, "
        "every plugin installed at its version")
    rows = {r["trial_id"]: r for _, r in df.iterrows()}
    chosen = random.Random(seed).sample(sorted(rows), min(trials, len(rows)))
    kernels = cpu_kernels()
    results, passed = [], True
    for tid in chosen:
        row = rows[tid]
        spec = rebuild(manifest["trials"][tid])
        differ = _differences(manifest["trials"][tid]["identity"], spec.identity())
        if any(not d.startswith("libraries.") for d in differ):
            raise DioError(f"{_label(row)}: this dio-bench plans it differently ({differ[0]} "
                           "differs): it cannot be rerun here")
        exact = not differ and row["cpu"] == kernels
        apart = f"libraries {', '.join(differ)}" if differ else "CPU kernels"
        why = ("exactly (the same CPU kernels and libraries)" if exact else
               f"within the nightly's tolerances ({apart} differ)")
        say(f"rerunning {_label(row)}: expected to reproduce {why}")
        new = export.frame([export.export_row(run_trial(spec))]).iloc[0]
        problems = compare(row, new, exact)
        results.append({"trial_id": tid, "exact": exact, "reproduced": not problems,
                        "differences": problems})
        passed &= not problems
        say(f"  {'reproduced' if not problems else 'NOT reproduced: ' + '; '.join(problems)}")
    record = {"bundle": bundle_digest(directory), "passed": passed, "cpu": kernels,
              "dio_bench": __version__, "rows": len(df),
              "verified": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "rerun": results}
    try:
        export.atomic_write(directory / VERIFICATION, json.dumps(record, indent=1) + "\n")
    except OSError as err:
        raise DioError(f"cannot record the verification in {directory}: {err.strerror}") from None
    return passed


def verification(directory: Path) -> dict[str, Any]:
    """A bundle's passed verification of exactly its current rows, or the one-line error."""
    record = _json(directory / VERIFICATION, "verification record") \
        if (directory / VERIFICATION).exists() else None
    if record is None:
        raise DioError(f"{directory}: not verified: run dio-bench verify {directory} first")
    if record.get("bundle") != bundle_digest(directory):
        raise DioError(f"{directory}: changed since it was verified: run dio-bench verify again")
    if record.get("passed") is not True:
        raise DioError(f"{directory}: its verification failed ({VERIFICATION})")
    return record


def gather(sources: Sequence[str | Path]) -> pd.DataFrame:
    """The rows of several exports and verified bundles (``DIR/rows.csv``), merged in memory:
    a bundle's rows are marked with its ``submission`` (the bundle's name, the trials it
    reran); a trial in two sources must have the same numbers in both (it is kept once),
    else the one-line error naming it."""
    frames = []
    for source in sources:
        path = Path(source)
        bundle = path.parent if path.name == ROWS and (path.parent / MANIFEST).exists() else None
        if bundle is not None:
            _, df = load(bundle)
            record = verification(bundle)
            df = df.assign(submission=f"{bundle.resolve().name}: rerun {len(record['rerun'])} "
                           f"of {record['rows']}, verified {record['verified'][:10]}")
        else:
            df = export.read(path)
        frames.append((path, df))
    seen: dict[str, tuple[Path, pd.Series]] = {}
    keep = []
    for path, df in frames:
        mask = []
        for _, row in df.iterrows():
            tid = row["trial_id"]
            if tid in seen:
                first_path, first = seen[tid]
                problems = compare(first, row, exact=True)
                if problems:
                    raise DioError(f"{_label(row)} is in {first_path} and in {path} with other "
                                   f"numbers ({problems[0]}): not merged")
                mask.append(False)
                continue
            seen[tid] = (path, row)
            mask.append(True)
        keep.append(df[mask])
    merged = pd.concat(keep, ignore_index=True)
    marks = (dict(zip(merged["trial_id"], merged["submission"].fillna("")))
             if "submission" in merged.columns else {})
    # through the CSV text, as every report reads rows; the marks ride beside it
    df = export.parse(export.to_text(merged.drop(columns="submission", errors="ignore")))
    return df.assign(submission=df["trial_id"].map(marks).fillna("")) if marks else df
