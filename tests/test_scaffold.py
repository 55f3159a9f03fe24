"""``dio-bench new``: the scaffolded plugin package passes its own tests as generated, and once
installed (``pip install -e``) dio-bench lists, checks, trains and reports its scenario."""

from __future__ import annotations

import json
import os
import py_compile
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from dio_bench import DioError
from dio_bench.cli import main
from dio_bench.oracle.rulepack import RulePack
from dio_bench.scaffold import scaffold

FILES = ["README.md", "pyproject.toml", "src/dio_bench_windy_bridge/__init__.py",
         "src/dio_bench_windy_bridge/adapter.py", "src/dio_bench_windy_bridge/env.py",
         "src/dio_bench_windy_bridge/scenarios.py",
         "src/dio_bench_windy_bridge/windy_bridge_fall.pl", "tests/test_windy_bridge.py"]


def test_new_writes_the_package(tmp_path, capsys):
    root = tmp_path / "plugin"
    assert main(["new", "windy-bridge", "--dir", str(root)]) == 0
    assert str(root) in capsys.readouterr().out
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()) == FILES
    for path in root.rglob("*.py"):
        py_compile.compile(str(path), doraise=True)
    pyproject = (root / "pyproject.toml").read_text()
    assert '[project.entry-points."dio_bench.scenarios"]' in pyproject
    assert 'windy-bridge = "dio_bench_windy_bridge.scenarios"' in pyproject
    pack = RulePack.from_file(root / "src/dio_bench_windy_bridge/windy_bridge_fall.pl")
    assert pack.labels == {"fall": -1.0} and pack.keys == {("move", 1), ("room", 2)}
    assert 'name="windy-bridge-small"' in (root / "src/dio_bench_windy_bridge/scenarios.py") \
        .read_text()


@pytest.mark.parametrize("name, expect", [
    ("Bridge", "invalid name 'Bridge'"),
    ("my_env", "invalid name 'my_env'"),
    ("2fast", "invalid name '2fast'"),
    ("gridworld", "a scenario family 'gridworld' is already registered"),
])
def test_bad_names(tmp_path, name, expect):
    with pytest.raises(DioError, match=expect):
        scaffold(name, tmp_path / "x")


def test_refuses_a_directory_in_use(tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "keep.txt").write_text("mine")
    with pytest.raises(DioError, match="already exists and is not an empty directory"):
        scaffold("bridge", tmp_path / "used")
    assert (tmp_path / "used" / "keep.txt").read_text() == "mine"
    proc = subprocess.run([sys.executable, "-m", "dio_bench.cli", "new", "Bad!"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_generated_tests_pass_as_generated(tmp_path):
    root = scaffold("bridge", tmp_path / "bridge")
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                          capture_output=True, text=True, timeout=600, cwd=root, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "11 passed" in proc.stdout


def _venv(path: Path) -> Path:
    """A virtualenv that sees this one's packages (torch, dio-bench ...), without copying them.

    ``--system-site-packages`` exposes the *base* interpreter's site-packages, not those of the
    virtualenv it was created from, so a ``.pth`` file adds this one's as a site directory
    (which also runs its ``.pth`` files: dio-bench's editable install)."""
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip",
                    str(path)], check=True, timeout=300)
    python = path / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; "
                           "print(sysconfig.get_paths()['purelib'])"], capture_output=True,
                          text=True, check=True).stdout.strip()
    parent = sysconfig.get_paths()["purelib"]
    Path(site, "_dio_bench_parent.pth").write_text(f"import site; site.addsitedir({parent!r})\n")
    return python


@pytest.mark.slow
def test_installed_plugin_is_listed_checked_and_run(tmp_path):
    root = scaffold("bridge", tmp_path / "bridge")
    python = _venv(tmp_path / "venv")

    def cli(*args: str) -> subprocess.CompletedProcess:
        proc = subprocess.run([str(python), "-m", "dio_bench.cli", *args], capture_output=True,
                              text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc

    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "-e", str(root)], check=True, timeout=600)
    assert "bridge-small" in cli("list").stdout
    checked = cli("check", "--scenario", "bridge-small").stdout
    # the contract's 8 checks, and its fingerprint: none recorded for a plugin's scenario yet
    assert "9 of 9 checks passed" in checked and "no fingerprint recorded" in checked
    out = cli("check", str(root / "src/dio_bench_bridge/bridge_fall.pl"), "--scenario",
              "bridge-small", "--plot", str(tmp_path / "fall.png")).stdout
    assert "fall: calibrated" in out and (tmp_path / "fall.png").exists()
    store = tmp_path / "r.sqlite"
    cli("run", "bridge-small", "--budget", "smoke", "--frames", "1024", "--deploy-episodes", "2",
        "--seeds", "1", "--results", str(store), "--leaderboards", str(tmp_path / "lb"),
        "--no-progress")
    cli("leaderboard", "--results", str(store), "--out", str(tmp_path / "board"))
    table = (tmp_path / "board" / "bridge-small.smoke.md").read_text()
    assert "bridge_fall.pl" in table and "| none |" in table


WALKTHROUGH = Path(__file__).resolve().parents[1] / "docs" / "adding-a-scenario.md"


def walkthrough_files(doc: str) -> dict[str, str]:
    """The files docs/adding-a-scenario.md shows: each under a bold `path` line."""
    return dict(re.findall(r"\*\*`([^`]+)`\*\*\n\n```[a-z]*\n(.*?)```\n", doc, re.S))


@pytest.mark.slow
def test_walkthrough_files_pass_their_own_tests(tmp_path):
    """The slippery LavaGap package, copied out of the walk-through, passes its tests."""
    files = walkthrough_files(WALKTHROUGH.read_text())
    assert {"pyproject.toml", "src/dio_lavagap/env.py", "src/dio_lavagap/adapter.py",
            "src/dio_lavagap/lava_fall.pl", "src/dio_lavagap/scenarios.py",
            "tests/test_lavagap.py"} <= set(files)
    root = tmp_path / "dio-lavagap"
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                          capture_output=True, text=True, timeout=600, cwd=root, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "3 passed" in proc.stdout


@pytest.mark.parametrize("kind, files, entry", [
    ("method", ["README.md", "pyproject.toml", "src/dio_bench_worst_hazard/__init__.py",
                "src/dio_bench_worst_hazard/method.py", "tests/test_worst_hazard.py"],
     '[project.entry-points."dio_bench.methods"]\n'
     'worst-hazard = "dio_bench_worst_hazard.method:WorstHazard"'),
    ("algorithm", ["README.md", "pyproject.toml", "src/dio_bench_worst_hazard/__init__.py",
                   "src/dio_bench_worst_hazard/learner.py",
                   "src/dio_bench_worst_hazard/worst-hazard.yml", "tests/test_worst_hazard.py"],
     '[project.entry-points."dio_bench.algorithms"]\n'
     'worst-hazard = "dio_bench_worst_hazard.learner:ALGORITHM"'),
])
def test_new_writes_a_method_or_learner_package(tmp_path, kind, files, entry):
    root = tmp_path / kind
    assert main(["new", "worst-hazard", "--kind", kind, "--dir", str(root)]) == 0
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()) == files
    for path in root.rglob("*.py"):
        py_compile.compile(str(path), doraise=True)
    assert entry in (root / "pyproject.toml").read_text()


@pytest.mark.parametrize("name, kind, expect", [
    ("dio", "method", "a method 'dio' is already registered"),
    ("ppo", "algorithm", "an algorithm 'ppo' is already registered"),
    ("mine", "learner", "unknown kind 'learner'"),
])
def test_new_refuses_taken_names_and_unknown_kinds(tmp_path, name, kind, expect):
    with pytest.raises(DioError, match=expect):
        scaffold(name, tmp_path / "x", kind)
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("kind", ["method", "algorithm"])
def test_generated_method_and_learner_tests_pass_as_generated(tmp_path, kind):
    """Their tests of behaviour pass from the source tree (the entry-point test needs the
    package installed: the slow end-to-end test installs it)."""
    root = scaffold("worst-hazard", tmp_path / kind, kind)
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-k", "not finds_it"], capture_output=True, text=True, timeout=600,
                          cwd=root, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "1 passed, 1 deselected" in proc.stdout


@pytest.mark.slow
def test_method_plugin_end_to_end(tmp_path):
    """docs/adding-a-method.md, followed: scaffold, install into a fresh venv, test, list,
    run, submit, verify (and a tampered bundle fails), merge onto the committed leaderboard."""
    from dio_bench import export, submission

    root = scaffold("worst-hazard", tmp_path / "worst-hazard", "method")
    python = _venv(tmp_path / "venv")

    def cli(*args: str, rc: int = 0) -> subprocess.CompletedProcess:
        proc = subprocess.run([str(python), "-m", "dio_bench.cli", *args], capture_output=True,
                              text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == rc, proc.stdout[-2000:] + proc.stderr[-3000:]
        return proc

    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "-e", str(root)], check=True, timeout=600)
    tested = subprocess.run([str(python), "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                            capture_output=True, text=True, timeout=600, cwd=root)
    assert "2 passed" in tested.stdout, tested.stdout[-3000:]
    listed = cli("list").stdout
    assert re.search(r"worst-hazard\s+dio-bench-worst-hazard 0\.1\.0\s+Worst hazard", listed)
    cli("run", "gridworld-intermediate", "--budget", "smoke", "--methods", "worst-hazard",
        "--seeds", "1", "--frames", "2048", "--deploy-episodes", "5", "--results",
        str(tmp_path / "my.sqlite"), "--export", str(tmp_path / "my.csv"), "--leaderboards",
        str(tmp_path / "lb"), "--no-progress")
    mine = export.read(tmp_path / "my.csv")
    assert sorted(mine["method"]) == ["none", "worst-hazard"]
    plugin = json.loads(mine.loc[mine["method"] == "worst-hazard", "identity"].iloc[0])
    assert plugin["method"]["plugin"]["package"] == "dio-bench-worst-hazard"

    cli("submit", "--export", "my.csv", "--out", "bundle")
    verified = cli("verify", "bundle", "--trials", "2").stdout
    assert verified.count("reproduce exactly") == 2 and verified.count("  reproduced") == 2
    merged = tmp_path / "merged"
    cli("leaderboard", "--from", str(COMMITTED), "--from", "bundle/rows.csv", "--out",
        str(merged), "--no-figures")
    page = (merged / "gridworld-intermediate.smoke.md").read_text()
    assert "| worst-hazard (external) |" in page and "| none (external) |" in page
    assert "2 (2 external)" in (merged / "README.md").read_text()

    # one deploy_success cell changed: refused by the manifest's digests, naming the trial
    rows = tmp_path / "bundle" / submission.ROWS
    df = export.read(rows)
    tid = df.loc[df["method"] == "worst-hazard", "trial_id"].iloc[0]
    df.loc[df["trial_id"] == tid, "deploy_success"] = 1 - df.loc[df["trial_id"] == tid,
                                                                  "deploy_success"]
    rows.write_text(export.to_text(df))
    err = cli("verify", "bundle", rc=2).stderr
    assert tid in err and "changed after dio-bench submit" in err
    # ... and changed with its digest too: the rerun does not reproduce it
    manifest_path = tmp_path / "bundle" / submission.MANIFEST
    manifest = json.loads(manifest_path.read_text())
    manifest["trials"][tid]["row"] = submission.row_digest(export.read(rows).set_index(
        "trial_id", drop=False).loc[tid])
    manifest_path.write_text(json.dumps(manifest))
    out = cli("verify", "bundle", "--trials", "2", rc=1).stdout
    assert "NOT reproduced: deploy_success" in out and "NOT verified" in out


COMMITTED = Path(__file__).resolve().parents[1] / "leaderboards" / "trials.csv"
