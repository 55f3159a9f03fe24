"""The committed leaderboards are what the committed export regenerates, byte for byte."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from dio_bench.cli import main

ROOT = Path(__file__).resolve().parent.parent
EXPORT = ROOT / "leaderboards" / "trials.csv"


def committed_pages() -> list[str]:
    """The pages of ``leaderboards/`` that git tracks (every page there, outside a git checkout).

    ``dio-bench run`` writes its page into ``leaderboards/`` by default, so the README's first
    command (a smoke run) leaves an untracked smoke page there: that page is the user's, not
    one the committed export should regenerate.
    """
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "leaderboards"], cwd=ROOT,
                                capture_output=True, text=True, timeout=60)
    except OSError:  # no git
        listed = None
    if listed is None or listed.returncode != 0 or not listed.stdout:
        return sorted(p.name for p in (ROOT / "leaderboards").glob("*.md"))
    paths = [Path(p) for p in listed.stdout.split("\0") if p]
    return sorted(p.name for p in paths if p.parent == Path("leaderboards") and p.suffix == ".md")


def _no_installed_versions(monkeypatch):
    """Pages read the export and the experiment data only: asking what is installed (a plan's
    library versions) is an error while they are written."""
    from dio_bench.harness import plan, spec

    def refuse(*a, **k):
        raise AssertionError("a report asked for the installed library versions")

    monkeypatch.setattr(spec, "library_versions", refuse)
    monkeypatch.setattr(plan, "library_versions", refuse)  # what the planner calls


@pytest.mark.skipif(not EXPORT.exists(), reason="no committed export in this checkout")
def test_leaderboards_regenerate_from_trials_csv(tmp_path, capsys, monkeypatch):
    _no_installed_versions(monkeypatch)
    assert main(["leaderboard", "--from", str(EXPORT), "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    pages = committed_pages()
    assert pages == sorted(p.name for p in tmp_path.glob("*.md"))
    for name in pages + sorted(p.name for p in tmp_path.glob("*.csv")):
        assert (tmp_path / name).read_bytes() == (ROOT / "leaderboards" / name).read_bytes(), name


REPORT = ROOT / "paper" / "REPORT.md"


@pytest.mark.skipif(not REPORT.exists(), reason="no committed paper report in this checkout")
def test_paper_report_regenerates_from_trials_csv(tmp_path, capsys, monkeypatch):
    _no_installed_versions(monkeypatch)
    assert main(["paper", "--report-only", "--export", str(EXPORT), "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert (tmp_path / "REPORT.md").read_bytes() == REPORT.read_bytes()


CONSTRAINTS = ROOT / ".ci" / "constraints.txt"


@pytest.mark.skipif(not EXPORT.exists(), reason="no committed export in this checkout")
def test_ci_installs_the_library_versions_the_committed_trials_ran_with():
    import json

    from dio_bench import export

    pinned = dict(line.split("==") for line in CONSTRAINTS.read_text().splitlines()
                  if line and not line.startswith("#"))
    used: dict[str, set[str]] = {}
    for text in export.read(EXPORT)["versions"]:
        for lib, version in json.loads(text).items():
            used.setdefault(lib, set()).add(version.split("+")[0])
    assert used.pop("torch") == {"2.13.0"}  # installed before the project, not by constraint
    assert {lib: sorted(v) for lib, v in used.items()} == {
        lib: [version] for lib, version in pinned.items()}


def test_every_committed_figure_fits_and_every_page_has_its_safety_chart():
    """No committed PNG is wider than the figures' limit (readable at 1,200 px), and every
    full-budget page has its safety-optimality chart beside it."""
    from PIL import Image

    from dio_bench.report.figures import MAX_WIDTH_PX

    pngs = sorted([*ROOT.glob("leaderboards/**/*.png"), *ROOT.glob("paper/figures/*.png")])
    assert len(pngs) > 30
    wide = [f"{p.relative_to(ROOT)}: {Image.open(p).size[0]} px" for p in pngs
            if Image.open(p).size[0] > MAX_WIDTH_PX]
    assert not wide, wide
    pages = [p for p in committed_pages() if p.endswith(".full.md")]
    missing = [p for p in pages
               if not (ROOT / "leaderboards" / p.replace(".md", ".safety.png")).exists()]
    assert pages and not missing, missing


def test_a_bench_of_any_family_measures_a_few_smoke_budgets():
    from dio_bench.bench import BENCH_FRAMES, default_frames

    assert default_frames("highway-intermediate") == 4 * 1024
    assert default_frames("gridworld-intermediate") == BENCH_FRAMES
