"""Submissions: a bundle's rows are checked against their ids and the manifest, a plugin they
name must be installed, and only verified bundles merge, marked external, never over a
committed trial with other numbers. Rows here are real committed rows (and forgeries of
them); the rerun of a trial is in tests/test_scaffold.py's end-to-end test (slow tier)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from dio_bench import export, submission
from dio_bench.cli import main
from dio_bench.errors import DioError
from dio_bench.identity import trial_id_of
from dio_bench.report.publish import page

COMMITTED = Path(__file__).resolve().parents[1] / "leaderboards" / "trials.csv"


@pytest.fixture(scope="module")
def committed() -> pd.DataFrame:
    return export.read(COMMITTED)


def arm(df: pd.DataFrame, method: str = "dio", seeds=(0, 1)) -> pd.DataFrame:
    g = df[(df["name"] == "gridworld-intermediate") & (df["method"] == method)
           & (df["budget"] == "full") & df["seed"].isin(seeds)]
    if method != "none":
        g = g[g["alpha"] == g["alpha"].min()]
    return g.reset_index(drop=True)


def forged(row: pd.Series, **changes) -> pd.Series:
    """A row whose identity record is changed (``seed``, ``method.plugin`` ...) and whose id
    and fields are made consistent with it again: what a careful forger writes."""
    record = json.loads(row["identity"])
    for key, value in changes.items():
        *path, last = key.split(".")
        target = record
        for part in path:
            target = target[part]
        target[last] = value
    out = row.copy()
    out["identity"], out["trial_id"] = export.compact(record), trial_id_of(record)
    scale = float(row["alpha"]) / float(row["beta"])
    out["seed"], out["alpha"] = record["seed"], record["alpha"]
    out["beta"] = record["alpha"] / scale
    return out


def bundle(tmp_path: Path, rows: pd.DataFrame, name: str = "bundle") -> Path:
    src = tmp_path / f"{name}.csv"
    src.write_text(export.to_text(rows))
    return submission.submit(src, tmp_path / name)


def edit(directory: Path, change, redigest: bool = False) -> None:
    """Change the bundle's rows (``change(df) -> df``); ``redigest``: the manifest too."""
    df = change(export.read(directory / submission.ROWS))
    (directory / submission.ROWS).write_text(export.to_text(df))
    if redigest:
        manifest = json.loads((directory / submission.MANIFEST).read_text())
        df = export.read(directory / submission.ROWS)
        manifest["trials"] = {r["trial_id"]: {"scenario": r["scenario"], "budget": r["budget"],
                                              "rules": r["rules"],
                                              "identity": json.loads(r["identity"]),
                                              "row": submission.row_digest(r)}
                              for _, r in df.iterrows()}
        (directory / submission.MANIFEST).write_text(json.dumps(manifest))


def stamp(directory: Path, passed: bool = True) -> None:
    """A verification record of the bundle as it is now (as dio-bench verify writes one)."""
    (directory / submission.VERIFICATION).write_text(json.dumps({
        "bundle": submission.bundle_digest(directory), "passed": passed, "rows": 2,
        "verified": "2026-12-21T00:00:00+00:00", "rerun": [{"trial_id": "x"}]}))


def test_a_bundle_holds_the_rows_their_specs_and_provenance(tmp_path, committed):
    rows = arm(committed)
    d = bundle(tmp_path, rows)
    manifest, df = submission.load(d)
    assert list(df["trial_id"]) == list(rows["trial_id"])
    entry = manifest["trials"][rows["trial_id"][0]]
    assert entry["scenario"] == "gridworld-intermediate" and entry["budget"] == "full"
    assert entry["rules"] == "dynamic_obstacles.pl"
    assert trial_id_of(entry["identity"]) == rows["trial_id"][0]
    assert manifest["cpu_kernels"] == sorted(set(rows["cpu"]))
    assert manifest["libraries"]["stable-baselines3"] and manifest["plugins"] == []
    assert (d / submission.ROWS).read_text() == export.to_text(rows)


def test_submit_refuses_a_used_directory_and_rows_without_records(tmp_path, committed):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "keep").write_text("mine")
    src = tmp_path / "rows.csv"
    src.write_text(export.to_text(arm(committed)))
    with pytest.raises(DioError, match="not an empty directory"):
        submission.submit(src, tmp_path / "used")
    src.write_text(export.to_text(arm(committed).assign(identity="")))
    with pytest.raises(DioError, match="no identity record"):
        submission.submit(src, tmp_path / "new")


def test_a_cell_changed_after_submit_is_refused_naming_the_trial(tmp_path, committed, capsys):
    d = bundle(tmp_path, arm(committed))
    tid = export.read(d / submission.ROWS)["trial_id"][1]
    edit(d, lambda df: df.assign(deploy_success=[df["deploy_success"][0], 0.99]))
    with pytest.raises(DioError, match=f"{tid}.*changed after dio-bench submit"):
        submission.load(d)
    assert main(["verify", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and tid in err[0]


@pytest.mark.parametrize("change, message", [
    (lambda df: pd.concat([df, df.iloc[[0]]]), "repeated trial_id"),
    (lambda df: df.assign(trial_id=["0" * 20, df["trial_id"][1]]), "does not match its identity"),
    (lambda df: df.assign(deploy_success=[float("nan"), df["deploy_success"][1]]),
     "deploy_success is not a number"),
    (lambda df: df.assign(deploy_success=[1.5, df["deploy_success"][1]]), "not in \\[0, 1\\]"),
    (lambda df: df.assign(seed=[7, df["seed"][1]]), "its identity record says"),
])
def test_forged_or_malformed_rows_are_refused_even_with_a_new_manifest(tmp_path, committed,
                                                                       change, message):
    d = bundle(tmp_path, arm(committed))
    edit(d, change, redigest=False)
    try:  # the manifest cannot be rewritten from rows the export reader refuses
        edit(d, lambda df: df, redigest=True)
    except DioError:
        pass
    with pytest.raises(DioError, match=message):
        submission.load(d)


def test_rows_and_manifest_must_name_the_same_trials(tmp_path, committed):
    d = bundle(tmp_path, arm(committed))
    extra = forged(arm(committed).iloc[0], seed=41)
    edit(d, lambda df: pd.concat([df, extra.to_frame().T]))
    with pytest.raises(DioError, match=f"{extra['trial_id']}.*not in the manifest"):
        submission.load(d)
    d2 = bundle(tmp_path, arm(committed), "two")
    edit(d2, lambda df: df.iloc[:1])
    with pytest.raises(DioError, match="in the manifest and has no row"):
        submission.load(d2)


def test_a_missing_plugin_is_named(tmp_path, committed):
    row = forged(arm(committed).iloc[0], **{"method.plugin": {
        "package": "dio-bench-elsewhere", "version": "0.2.0", "shapes": "ab" * 32}})
    d = bundle(tmp_path, row.to_frame().T)
    manifest, df = submission.load(d)
    assert manifest["plugins"] == [{"kind": "method", "name": "dio", "package":
                                    "dio-bench-elsewhere", "version": "0.2.0",
                                    "shapes": "ab" * 32, "source": None}]
    with pytest.raises(DioError, match=f"{row['trial_id']}.*dio-bench-elsewhere 0.2.0.*install"):
        submission.check_plugins(df)


def test_only_a_verified_unchanged_bundle_merges(tmp_path, committed):
    d = bundle(tmp_path, arm(committed, seeds=(0,)).pipe(
        lambda g: forged(g.iloc[0], seed=77).to_frame().T))
    rows = str(d / submission.ROWS)
    with pytest.raises(DioError, match="not verified: run dio-bench verify"):
        submission.gather([COMMITTED, rows])
    stamp(d, passed=False)
    with pytest.raises(DioError, match="verification failed"):
        submission.gather([COMMITTED, rows])
    stamp(d)
    merged = submission.gather([COMMITTED, rows])
    assert len(merged) == len(committed) + 1
    assert (merged["submission"] != "").sum() == 1
    edit(d, lambda df: df.assign(deploy_success=0.5), redigest=True)
    with pytest.raises(DioError, match="changed since it was verified"):
        submission.gather([COMMITTED, rows])


def test_a_collision_with_other_numbers_is_refused_and_changes_nothing(tmp_path, committed):
    before = COMMITTED.read_bytes()
    d = bundle(tmp_path, arm(committed))
    stamp(d)
    kept = submission.gather([COMMITTED, d / submission.ROWS])
    assert len(kept) == len(committed) and (kept["submission"] == "").all()  # ours, once
    tid = export.read(d / submission.ROWS)["trial_id"][0]
    edit(d, lambda df: df.assign(deploy_success=[0.123, df["deploy_success"][1]]), redigest=True)
    stamp(d)
    with pytest.raises(DioError, match=f"{tid}.*with other numbers.*deploy_success"):
        submission.gather([COMMITTED, d / submission.ROWS])
    out = tmp_path / "board"
    assert main(["leaderboard", "--from", str(COMMITTED), "--from", str(d / submission.ROWS),
                 "--out", str(out), "--no-figures"]) == 2
    assert not out.exists() and COMMITTED.read_bytes() == before


def test_external_arms_are_marked_on_the_page(tmp_path, committed):
    # a new arm (dio at another alpha), at seeds no committed trial has
    theirs = pd.concat([forged(r, seed=100 + i, alpha=0.25)
                        for i, (_, r) in enumerate(arm(committed).iterrows())], axis=1).T
    d = bundle(tmp_path, theirs)
    stamp(d)
    merged = submission.gather([COMMITTED, d / submission.ROWS])
    g = merged[(merged["name"] == "gridworld-intermediate") & (merged["budget"] == "full")]
    text, flat = page("gridworld-intermediate — full budget", g)
    assert "| dio (external) | dynamic_obstacles.pl | 0.25 |" in text, text
    assert "external trials" in text and "2 from bundle: rerun 1 of 2" in text
    assert flat["external"].eq(True).sum() == 1
    ours, _ = page("gridworld-intermediate — full budget", g[g["submission"] == ""])
    assert "(external)" not in ours and "external trials" not in ours
