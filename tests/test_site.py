"""dio-bench site: self-contained HTML from the export, and the site in a real browser
(headless Chromium, Debian's package, driven by playwright)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from dio_bench import export
from dio_bench.cli import main
from dio_bench.report import site

ROOT = Path(__file__).resolve().parents[1]
EXPORT = ROOT / "leaderboards" / "trials.csv"
pytestmark = pytest.mark.skipif(not EXPORT.exists(), reason="no committed export")


def _local_refs(page: Path) -> list[str]:
    return re.findall(r'(?:href|src)="([^"#]+)"', page.read_text())


def test_the_site_is_self_contained_and_its_links_resolve(tmp_path):
    df = export.read(EXPORT)
    df = df[df["name"].isin(["gridworld-minimal", "highway-sparse"])]
    pages = site.build(df, tmp_path, figures=False)
    index = tmp_path / "index.html"
    assert index in pages and (tmp_path / "paper.html").exists()
    assert (tmp_path / "gridworld-minimal.full.seeds.html").exists()
    for page in pages:
        for ref in _local_refs(page):
            # no server, no CDN: every reference is a file of the site
            assert not ref.startswith(("http:", "https:", "//")), (page.name, ref)
            if not ref.startswith("../"):
                assert (tmp_path / ref).exists(), (page.name, ref)
    text = index.read_text()
    assert "<script>" in text and "<style>" in text
    # the cross-scenario table: one column per scenario of the export, `none` first
    assert "<th>gridworld-minimal</th>" in text and "<th>highway-sparse</th>" in text
    assert re.search(r"<tr>\s*<td>none</td>", text)


def test_a_wrong_source_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["site", "--from", str(tmp_path / "missing.csv"), "--out",
                 str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "missing.csv" in err and err.count("\n") == 1


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no chromium on this machine (CI installs Debian's package: "
                    "apt-get install -y chromium)")
    sync = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(pip install -e '.[test]')")
    with sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        yield b
        b.close()


@pytest.mark.slow
def test_the_site_in_a_real_browser(tmp_path, browser):
    from PIL import Image

    from dio_bench.scenarios import registry

    assert main(["site", "--from", str(EXPORT), "--out", str(tmp_path)]) == 0
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto((tmp_path / "index.html").as_uri())
    shot = tmp_path / "index.png"
    page.screenshot(path=str(shot))
    pixels = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert pixels.std() > 10  # not a blank page
    # the cross-scenario table: one row per method, one column per registered scenario
    table = page.locator("table").first
    heads = [h.strip() for h in table.locator("thead th").all_inner_texts()]
    assert heads[0] == "method" and sorted(heads[1:]) == sorted(registry())
    methods = table.locator("tbody tr td:first-child").all_inner_texts()
    assert len(methods) == len(set(methods)) and methods[0] == "none"
    # sort by the method column: the rows come back in order
    table.locator("thead th").first.click()
    after = table.locator("tbody tr td:first-child").all_inner_texts()
    assert after == sorted(after, key=str.lower) or after == sorted(after)
    # follow a scenario's link; its figures load
    page.locator("a[href='gridworld-intermediate.full.html']").first.click()
    page.wait_for_load_state()
    assert page.title().startswith("gridworld-intermediate")
    images = page.locator("img")
    assert images.count() >= 4
    loaded = page.evaluate("Array.from(document.images).every(i => i.complete && "
                           "i.naturalWidth > 0)")
    assert loaded
    assert errors == []
