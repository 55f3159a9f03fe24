"""The migration of committed trials to identity records: a verified row gets the id today's
planner gives the same trial; a row whose behaviour cannot be verified keeps its old id and is
listed with why."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from dio_bench import experiments, export
from dio_bench.check import fingerprint
from dio_bench.migrate import migrate

ROOT = Path(__file__).resolve().parent.parent
EXPORT = ROOT / "leaderboards" / "trials.csv"
MAPPING = ROOT / "leaderboards" / "migration" / "ids.csv"


def _as_before(rows: pd.DataFrame) -> pd.DataFrame:
    """Committed rows as they were before the migration: their old ids, no identity record,
    the versions they recorded (without the three libraries identity records added)."""
    old = pd.read_csv(MAPPING, dtype=str).set_index("new_id")["old_id"]
    out = rows.copy()
    out["trial_id"] = [old[t] for t in out["trial_id"]]
    out["identity"] = ""
    out["versions"] = [export.compact({k: v for k, v in json.loads(t).items()
                                       if k not in ("problog", "PySDD", "sb3-contrib")})
                       for t in out["versions"]]
    return out.drop(columns=["env_version", "method_version"])


def _today(scenario, methods):
    return {"env": f"env-{scenario}", "methods": {m: f"m-{m}" for m in methods}}


@pytest.fixture(scope="module")
def committed():
    if not MAPPING.exists():
        pytest.skip("no migration record in this checkout")
    df = export.read(EXPORT)
    # the rows the migration carried over (later rows were born with identity records): a
    # few of each method and family
    migrated = set(pd.read_csv(MAPPING, dtype=str)["new_id"])
    df = df[df["trial_id"].isin(migrated)]
    return df.groupby(["family", "method"]).head(2).reset_index(drop=True)


def test_a_verified_row_gets_the_id_the_planner_gives_it(committed):
    before = _as_before(committed)
    out = migrate(before, lambda commit, s, ms: _today(s, ms), today=_today)
    assert out.unverified == []
    assert list(out.rows["trial_id"]) == list(committed["trial_id"])
    # and that id is the one `dio-bench run` plans for the same cell
    planned = {c.key(): c for name in experiments.names() for c in experiments.cells(name)}
    from dio_bench.harness.plan import row_key, specify

    checked = 0
    for _, r in committed.iterrows():
        if row_key(r) in planned:  # (a few committed rows ran with other PPO settings)
            [spec] = specify([planned[row_key(r)]])
            assert spec.trial_id == r["trial_id"]
            checked += 1
    assert checked >= len(committed) - 2


def test_a_row_whose_behaviour_changed_keeps_its_old_id_and_is_listed(committed):
    before = _as_before(committed)
    changed = before["commit"].iloc[0].removesuffix("-dirty")

    def at(commit, scenario, methods):
        found = _today(scenario, methods)
        return {**found, "env": "other"} if commit == changed else found

    out = migrate(before, at, today=_today)
    hit = before["commit"].str.removesuffix("-dirty") == changed
    assert len(out.unverified) == int(hit.sum()) > 0
    assert all("behaved differently" in u["why"] for u in out.unverified)
    assert set(out.rows.loc[hit.values, "trial_id"]) == set(before.loc[hit, "trial_id"])


def test_the_fingerprint_runs_against_the_package_it_is_given(tmp_path):
    """The tool fingerprints whatever dio-bench comes first on the path: the migration gives it
    an archive of a row's commit. Here, today's package, through the same subprocess path."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, fingerprint.__file__, "gridworld-minimal", "none"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert found["env"] == fingerprint.committed()["gridworld-minimal"]["env"]
