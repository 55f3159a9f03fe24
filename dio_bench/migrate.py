"""Carry committed trials over to identity records, verifying each before it keeps counting.

Trials run before identity records had ids hashed from their spec *with the bytes of their
family's module* (``source_sha``) and their budget's name. Their numbers are still what they
were; only their names change. A row is carried over when:

1. its behaviour is today's: the fingerprints of its scenario and of its method computed by
   the dio-bench *of the row's commit* (an archive of that commit, run through
   :mod:`dio_bench.check.fingerprint`) equal today's;
2. what its method read is today's: the rule pack hash it recorded is the prefix of today's
   pack's;
3. it is a planned trial: it matches a cell of an experiment (which gives the exact weight:
   the export keeps 6 significant digits).

Its new id is then the hash of the identity record built from the row and today's versions
(the scenario's and the method's are 1 for every trial before them). The three libraries
identity records added (problog, PySDD, sb3-contrib) were not recorded by the rows; each is
given the version installed here, which the row's session installed from the same package
index (a stated assumption, in ``leaderboards/migration/README.md``). A row that fails a check
keeps its old id and is listed with why: it is neither silently kept nor dropped.

Run it as ``python -m dio_bench.migrate leaderboards/trials.csv`` from a git checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import pandas as pd

from dio_bench import experiments, export, methods
from dio_bench.check import fingerprint
from dio_bench.harness.plan import Cell, row_key
from dio_bench.harness.spec import library_versions
from dio_bench.identity import identity_record, trial_id_of
from dio_bench.oracle.rulepack import RulePack
from dio_bench.scenarios import get

#: the libraries that identity records added to the rows' recorded versions
ADDED_LIBRARIES = ("problog", "PySDD", "sb3-contrib")
#: (commit, scenario, methods) -> that commit's fingerprints ({"env": h, "methods": {m: h}})
FingerprintAt = Callable[[str, str, list[str]], dict[str, Any]]


@dataclass
class Outcome:
    """What the migration did: the rows (with new ids where verified), and per row why not."""

    rows: pd.DataFrame
    mapping: list[dict[str, Any]] = field(default_factory=list)
    unverified: list[dict[str, Any]] = field(default_factory=list)
    commits: list[dict[str, Any]] = field(default_factory=list)


def _loose(key: tuple) -> tuple:
    """A cell key without its hyperparameters (the third field)."""
    return key[:2] + key[3:]


def planned_cells() -> dict[tuple, Cell]:
    """Every cell of every named experiment, by key (what a committed row can be), and by its
    key without hyperparameters (a row run with other settings, such as the side-by-side runs
    of the earlier PPO settings: the cell gives its exact weight, the row its settings)."""
    out: dict[tuple, Cell] = {}
    for name in experiments.names():
        for cell in experiments.cells(name):
            out.setdefault(cell.key(), cell)
            out.setdefault(_loose(cell.key()), cell)
    return out


def fingerprint_at_commit(repo: Path) -> FingerprintAt:
    """Fingerprints computed by the dio-bench of a commit of ``repo``: an archive of that
    commit's ``dio_bench/``, ``envs/`` and ``rules/`` laid out as the installed package, with
    today's :mod:`dio_bench.check.fingerprint` run against it in a subprocess."""
    cache: dict[str, Path] = {}
    tool = Path(fingerprint.__file__).resolve()

    def tree(commit: str) -> Path:
        if commit not in cache:
            root = Path(tempfile.mkdtemp(prefix=f"dio-migrate-{commit}-"))
            archive = subprocess.run(["git", "-C", str(repo), "archive", commit, "dio_bench",
                                      "envs", "rules"], capture_output=True, check=True)
            subprocess.run(["tar", "-x", "-C", str(root)], input=archive.stdout, check=True)
            shutil.move(str(root / "envs"), str(root / "dio_bench" / "envs"))
            shutil.move(str(root / "rules"), str(root / "dio_bench" / "rules"))
            cache[commit] = root
        return cache[commit]

    def at(commit: str, scenario: str, method_names: list[str]) -> dict[str, Any]:
        root = tree(commit)
        env = {**os.environ, "PYTHONPATH": str(root)}
        s = get(scenario)
        # a setting registered after the commit (gridworld-xl, from a module of its own that
        # was not yet committed) is fingerprinted as its family at its parameters
        like = ["--like", s.family, json.dumps(dict(s.params))]
        # run the tool as a plain file from a folder without dio_bench, so that the package
        # imported is the commit's (the path's first entry), not today's install
        out = subprocess.run([sys.executable, str(tool), scenario, *method_names, *like],
                             capture_output=True, text=True, env=env, cwd=root, timeout=1800)
        if out.returncode != 0:
            last = (out.stderr.strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"fingerprint at {commit} failed: {last}")
        found = json.loads(out.stdout.strip().splitlines()[-1])
        if not Path(found.pop("package")).resolve().is_relative_to(root.resolve()):
            raise RuntimeError(f"fingerprint at {commit} imported another dio-bench")
        return found

    return at


def _reads(method: str, rules_sha12: str, pack_path: Path | None) -> str | None:
    """What the row's method read, by today's pack, if the row read today's pack."""
    if pack_path is None:
        return "" if method == "none" else None
    pack = RulePack.from_file(pack_path)
    if not pack.sha256.startswith(rules_sha12):
        return None
    return methods.get(method).reads(pack)


def migrate(df: pd.DataFrame, fingerprint_at: FingerprintAt,
            today: Callable[[str, list[str]], dict[str, Any]] | None = None) -> Outcome:
    """New ids for the old rows of export frame ``df`` (rows with an identity are kept)."""
    today = today or fingerprint.compute
    cells = planned_cells()
    old = df[df.get("identity", pd.Series("", index=df.index)).fillna("") == ""]
    outcome = Outcome(rows=df.copy())
    # fingerprints: per commit (a dirty one is checked at its base) and scenario, the methods
    # its rows used
    wanted: dict[tuple[str, str], set[str]] = {}
    for r in old.itertuples():
        wanted.setdefault((str(r.commit).removesuffix("-dirty"), r.scenario), set()).add(r.method)
    now: dict[str, dict[str, Any]] = {}
    verdict: dict[tuple[str, str], dict[str, Any]] = {}
    for (commit, scenario), used in sorted(wanted.items()):
        if scenario not in now:
            now[scenario] = today(scenario, fingerprint.applicable_methods(scenario))
        try:
            then = fingerprint_at(commit, scenario, sorted(used))
            error = None
        except (RuntimeError, subprocess.SubprocessError, OSError, ValueError) as err:
            then, error = {"env": None, "methods": {}}, str(err)
        ok = {"env": then["env"] == now[scenario]["env"],
              **{m: then["methods"].get(m) == now[scenario]["methods"].get(m) for m in used}}
        verdict[commit, scenario] = {"ok": ok, "error": error}
        outcome.commits.append({"commit": commit, "scenario": scenario,
                                "methods": " ".join(sorted(used)),
                                "env": then["env"] or "–", "today": now[scenario]["env"],
                                "equal": all(ok.values()), "error": error or ""})

    index = {i: i for i in outcome.rows.index}
    for i, r in old.iterrows():
        commit = str(r["commit"]).removesuffix("-dirty")
        v = verdict[commit, r["scenario"]]
        why = None
        if v["error"]:
            why = v["error"]
        elif not v["ok"]["env"]:
            why = f"scenario {r['scenario']} behaved differently at {commit}"
        elif not v["ok"][r["method"]]:
            why = f"method {r['method']} behaved differently at {commit}"
        cell = cells.get(row_key(r)) or cells.get(_loose(row_key(r)))
        if why is None and cell is None:
            why = "matches no cell of any experiment"
        reads = None
        if why is None:
            reads = _reads(r["method"], str(r["rules_sha"]), cell.rules)
            if reads is None:
                why = f"its rule pack {r['rules']} ({r['rules_sha']}) is not today's"
        if why is not None:
            outcome.unverified.append({"trial_id": r["trial_id"], "name": r["name"],
                                       "method": r["method"], "seed": int(r["seed"]),
                                       "commit": r["commit"], "why": why})
            continue
        recorded = json.loads(r["versions"])
        libraries = {**recorded, **{lib: v for lib, v in library_versions(()).items()
                                    if lib in ADDED_LIBRARIES}}
        scenario = get(r["scenario"])
        record = identity_record(
            family=scenario.family, env_version=1, params=dict(scenario.params),
            method=r["method"], method_version=1, reads=reads, algo=r["algo"],
            hyperparams=json.loads(r["hyperparams"]), alpha=cell.alpha, tau=cell.tau,
            seed=int(r["seed"]), frames=int(r["frames"]),
            deploy_episodes=int(r["deploy_episodes"]), libraries=libraries)
        new_id = trial_id_of(record)
        j = index[i]
        outcome.rows.loc[j, "trial_id"] = new_id
        outcome.rows.loc[j, "versions"] = export.compact(libraries)
        outcome.rows.loc[j, "env_version"] = 1
        outcome.rows.loc[j, "method_version"] = 1
        outcome.rows.loc[j, "identity"] = export.compact(record)
        outcome.mapping.append({"old_id": r["trial_id"], "new_id": new_id, "name": r["name"],
                                "commit": r["commit"],
                                "note": ("run from a dirty worktree: checked at its base commit"
                                         if str(r["commit"]).endswith("-dirty") else "")})
    outcome.rows = outcome.rows.drop(columns=[c for c in ("source_sha",)
                                              if c in outcome.rows.columns])
    return outcome


def report(outcome: Outcome) -> str:
    """``leaderboards/migration/README.md``: what was checked, at which commit, and what was not."""
    lines = ["# Migration of the committed trials to identity records", "",
             "Generated by `python -m dio_bench.migrate`; see `dio_bench/migrate.py` for the "
             "checks. Old and new ids of every row: `leaderboards/migration/ids.csv`.", "",
             f"- **rows carried over**: {len(outcome.mapping)}",
             f"- **rows not verified (kept under their old id)**: {len(outcome.unverified)}",
             "- **libraries added to the rows' recorded versions**: "
             + ", ".join(f"{lib} {v}" for lib, v in library_versions(()).items()
                         if lib in ADDED_LIBRARIES)
             + " (installed here; the rows did not record them: assumed to be what their "
               "sessions installed from the same package index)",
             "- **rows run from a dirty worktree (fingerprint checked at the base commit)**: "
             f"{sum(1 for m in outcome.mapping if m['note'])}", "",
             "## Fingerprints at each commit the rows were run at", "",
             "| commit | scenario | methods of its rows | scenario fingerprint then | today | "
             "all equal |", "|---|---|---|---|---|---|"]
    for c in outcome.commits:
        lines.append(f"| {c['commit']} | {c['scenario']} | {c['methods']} | {c['env']} | "
                     f"{c['today']} | {'yes' if c['equal'] else 'NO ' + c['error']} |")
    if outcome.unverified:
        lines += ["", "## Rows not verified", "", "| trial | setting | method | seed | commit | "
                  "why |", "|---|---|---|---|---|---|"]
        lines += [f"| {u['trial_id']} | {u['name']} | {u['method']} | {u['seed']} | "
                  f"{u['commit']} | {u['why']} |" for u in outcome.unverified]
    return "\n".join(lines) + "\n"


def main(argv: Iterable[str]) -> int:
    argv = list(argv)
    path = Path(argv[0] if argv else "leaderboards/trials.csv")
    repo = Path(subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True,
                               text=True, check=True).stdout.strip())
    df = export.read(path)
    outcome = migrate(df, fingerprint_at_commit(repo))
    record = path.parent / "migration"
    export.atomic_write(record / "README.md", report(outcome))
    export.atomic_write(record / "ids.csv",
                        pd.DataFrame(outcome.mapping).to_csv(index=False, lineterminator="\n"))
    export.atomic_write(path, export.to_text(outcome.rows))
    print(f"{len(outcome.mapping)} rows carried over, {len(outcome.unverified)} not verified "
          f"-> {path}, {record / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
