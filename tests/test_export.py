"""The compact export: stable bytes, merge without loss, and clear errors on bad files."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dio_bench import DioError
from dio_bench import export as ex


def row(i: int, **kw) -> dict:
    base = {"trial_id": f"t{i:03d}", "name": "gridworld-intermediate", "scenario":
            "gridworld-intermediate", "family": "gridworld", "density": 0.1, "method": "dio",
            "algo": "ppo", "alpha": 64.0, "beta": 1.0, "seed": i, "budget": "smoke",
            "frames": 2048, "frames_trained": 2048, "deploy_episodes": 10, "rules": "p.pl",
            "rules_sha": "abc", "hyperparams": "{}", "env_version": 1, "versions": "{}",
            "protocol": 2, "trusted_rules": False, "train_failure": 100 + i,
            "deploy_success": 0.5, "convergence": "converged", "version": "0.1.0",
            "commit": "", "started": "2026-01-01T00:00:00", "finished": "2026-01-01T00:01:00"}
    return {**base, **kw}


def test_same_rows_same_bytes_in_any_order():
    rows = [row(i) for i in range(5)]
    assert ex.to_text(rows) == ex.to_text(rows[::-1])
    df = ex.parse(ex.to_text(rows))
    assert list(df["seed"]) == [0, 1, 2, 3, 4] and ex.to_text(df) == ex.to_text(rows)


def test_same_rows_same_bytes_however_merged(tmp_path):
    # a run that never converged has no converged_at: merged alone (as a sweep merges each
    # trial), its all-gap column once made the file's column object, printed as "300000.0"
    rows = [row(0, converged_at=300000), row(1, converged_at=None), row(2, converged_at=None)]
    path = tmp_path / "t.csv"
    ex.merge(path, rows[:2])
    ex.merge(path, rows[2:])
    assert path.read_text() == ex.to_text(rows)
    assert [line.split(",")[ex.COLUMNS.index("converged_at")]
            for line in path.read_text().splitlines()[1:]] == ["300000", "", ""]


def test_cpu_kernels_are_kept_and_older_rows_read_as_not_recorded():
    from dio_bench.report.publish import provenance

    # an export from before the column
    older = ex.parse(ex.to_text([row(0)])).drop(columns="cpu").to_csv(index=False)
    both = ex.parse(ex.to_text([*ex.parse(older).to_dict("records"), row(1, cpu="AVX2 AMD EPYC")]))
    assert list(both["cpu"]) == ["", "AVX2 AMD EPYC"]
    assert provenance(both)["CPU kernels"] == "not recorded (1), AVX2 AMD EPYC (1)"


def test_merge_adds_and_replaces_by_trial_id(tmp_path):
    path = tmp_path / "t.csv"
    ex.merge(path, [row(0), row(1)])
    ex.merge(path, [row(1, train_failure=7), row(2)])
    df = ex.read(path)
    assert list(df["trial_id"]) == ["t000", "t001", "t002"]
    assert df.set_index("trial_id").loc["t001", "train_failure"] == 7
    assert ex.done_ids(path) == {"t000", "t001", "t002"} and ex.done_ids(tmp_path / "no") == set()


def test_concurrent_merges_lose_no_row(tmp_path):
    path = tmp_path / "t.csv"
    code = ("import sys; from dio_bench import export as ex; sys.path.insert(0, %r); "
            "from test_export import row; [ex.merge(sys.argv[1], [row(int(sys.argv[2]) * 100 + i)]) "
            "for i in range(15)]") % str(__import__("pathlib").Path(__file__).parent)
    procs = [subprocess.Popen([sys.executable, "-c", code, str(path), str(k)]) for k in range(3)]
    assert all(p.wait(120) == 0 for p in procs)
    assert len(ex.read(path)) == 45


@pytest.mark.parametrize("content, match", [
    (b"", "empty file"),
    (b"a,b,c\n1,2,3\n", "not a dio-bench export \\(no column 'trial_id'\\)"),
    (b"\x89PNG\r\n\x1a\n\x00\x00binary", "not a"),
    (b"SQLite format 3\x00" + bytes(200), "not a"),
])
def test_foreign_files_are_one_line_errors(tmp_path, content, match):
    path = tmp_path / "x.csv"
    path.write_bytes(content)
    with pytest.raises(DioError, match=match) as err:
        ex.read(path)
    assert "\n" not in str(err.value) and "x.csv" in str(err.value)


def test_truncated_and_corrupt_exports_name_the_line(tmp_path):
    path = tmp_path / "t.csv"
    ex.merge(path, [row(0), row(1), row(2)])
    text = path.read_text()
    (tmp_path / "trunc.csv").write_text(text[: len(text) // 2])
    try:
        ex.read(tmp_path / "trunc.csv")  # a cut last line is still CSV: either read or refused
    except DioError as err:
        assert "trunc.csv" in str(err)
    lines = text.splitlines()
    head = lines[0].split(",")
    bad = lines[2].split(",")
    bad[head.index("train_failure")] = "many"
    (tmp_path / "bad.csv").write_text("\n".join([lines[0], lines[1], ",".join(bad)]) + "\n")
    with pytest.raises(DioError, match=r"bad.csv:3: column 'train_failure' is not a number"):
        ex.read(tmp_path / "bad.csv")
    dup = "\n".join([lines[0], lines[1], lines[1]]) + "\n"
    (tmp_path / "dup.csv").write_text(dup)
    with pytest.raises(DioError, match=r"dup.csv:3: missing or repeated trial_id"):
        ex.read(tmp_path / "dup.csv")


def test_size_is_bounded(tmp_path, monkeypatch):
    path = tmp_path / "big.csv"
    path.write_text("x" * 2048)
    monkeypatch.setattr(ex, "MAX_BYTES", 1024)
    with pytest.raises(DioError, match="larger than an export can be"):
        ex.read(path)


def test_cli_errors_for_bad_exports(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("a,b\n1,2\n")
    proc = subprocess.run([sys.executable, "-m", "dio_bench.cli", "leaderboard", "--from",
                           str(path), "--out", str(tmp_path / "lb")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "x.csv" in proc.stderr


def test_an_older_export_is_read_under_todays_outcome_words():
    """Deployment columns once said `crash` where every training column and the outcome say
    `failure`: an older export reads as if written today."""
    old = ex.to_text([row(0, deploy_crash=0.2, deploy_crash_lo=0.1, deploy_crash_hi=0.3,
                          deploy_agent_crash_rate=0.4)])
    df = ex.parse(old)
    assert df.loc[0, "deploy_failure"] == 0.2 and df.loc[0, "deploy_failure_hi"] == 0.3
    assert df.loc[0, "deploy_agent_failure_rate"] == 0.4
    assert not [c for c in df.columns if "crash" in c]


def test_a_row_whose_identity_was_edited_is_refused():
    from dio_bench.identity import identity_record, trial_id_of

    record = identity_record(family="gridworld", env_version=1, params={}, method="dio",
                             method_version=1, reads="", algo="ppo", hyperparams={},
                             alpha=64.0, tau=None, seed=0, frames=2048, deploy_episodes=10,
                             libraries={})
    good = row(0, trial_id=trial_id_of(record), identity=ex.compact(record))
    assert len(ex.parse(ex.to_text([good]))) == 1
    forged = {**good, "identity": ex.compact({**record, "seed": 1})}
    with pytest.raises(DioError, match="does not match its identity record"):
        ex.parse(ex.to_text([forged]))
    # the record and the id agree, the row's own seed does not: another trial's numbers
    with pytest.raises(DioError, match="column 'seed' is '1', its identity record says 0"):
        ex.parse(ex.to_text([{**good, "seed": 1}]))


def test_a_killed_writers_temporary_file_is_cleared_by_the_next_merge(tmp_path):
    path = tmp_path / "t.csv"
    ex.merge(path, [row(0)])
    litter = tmp_path / ".t.csv.abc123"  # what a writer killed mid-write leaves
    litter.write_text("half")
    ex.merge(path, [row(1)])
    assert not litter.exists() and len(ex.read(path)) == 2


def test_a_method_column_may_carry_its_arm_s_settings_and_nothing_else():
    from dio_bench.export import _METHOD

    assert _METHOD.fullmatch("plpg:safety_weight=2")
    assert _METHOD.fullmatch("plpg:safety_weight=1e-05,other=0.5")
    for forged in ("plpg:safety_weight=2|x", "plpg:", "plpg:Safety=1", "plpg:a=1:b=2",
                   "plpg:a=<b>", ":a=1"):
        assert not _METHOD.fullmatch(forged), forged
