"""The prose cites files that exist: a page renamed by the leaderboards leaves no dead reference."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", ROOT / "paper" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: a repository path in backticks, as the docs cite one
CITED = re.compile(r"`((?:leaderboards|docs|paper|rules|envs|benchmarks|tests|dio_bench|\.ci)/"
                   r"[\w.*/-]*)")
#: paths that name another tree, on purpose: (doc, path) -> whose tree
ELSEWHERE = {
    ("docs/adding-a-scenario.md", "tests/test_lavagap.py"): "the tutorial's plugin",
    ("docs/adding-a-scenario.md", "leaderboards/lavagap-slippery.smoke.md"): "the tutorial's run",
    ("docs/extending.md", "dio_bench/rules/"): "an installed copy",
    ("docs/adding-a-method.md", "tests/test_worst_hazard.py"): "the tutorial's plugin",
    ("docs/adding-a-method.md", "leaderboards/gridworld-intermediate.smoke.md"):
        "the tutorial's run",
    ("README.md", "paper/smoke/"): "a smoke run's output, ignored by git",
}


def cited_paths() -> list[tuple[str, int, str]]:
    out = []
    for doc in DOCS:
        for number, line in enumerate(doc.read_text().splitlines(), 1):
            out += [(str(doc.relative_to(ROOT)), number, m.group(1).rstrip("."))
                    for m in CITED.finditer(line)]
    return out


def test_the_docs_cite_paths_that_exist():
    cited = cited_paths()
    assert len(cited) > 50, "the pattern no longer finds the docs' citations"
    missing = [f"{doc}:{number}: {path}" for doc, number, path in cited
               if (doc, path) not in ELSEWHERE
               and not (list(ROOT.glob(path)) if "*" in path else (ROOT / path).exists())]
    assert not missing, "\n".join(missing)


def test_the_exceptions_are_still_cited():
    cited = {(doc, path) for doc, _, path in cited_paths()}
    assert set(ELSEWHERE) <= cited, set(ELSEWHERE) - cited


def test_the_scenario_cards_are_the_registry_s():
    from dio_bench.report import cards
    from dio_bench.scenarios import registry

    text = (ROOT / "docs" / "scenarios.md").read_text()
    assert cards.page() == text  # regenerate: python -m dio_bench.report.cards
    assert all(f"## {name}\n" in text for name in registry())


def test_the_readme_repeats_the_index_s_standings():
    from dio_bench.report.publish import STANDINGS_BEGIN, STANDINGS_END

    def block(text: str) -> str:
        assert text.count(STANDINGS_BEGIN) == 1 and text.count(STANDINGS_END) == 1
        return text[text.index(STANDINGS_BEGIN):text.index(STANDINGS_END)]

    index = (ROOT / "leaderboards" / "README.md").read_text()
    # after a regeneration: copy the index's lines between the markers into the README
    assert block((ROOT / "README.md").read_text()) == block(index)
    assert block(index).count("\n- **") >= 3  # a line per family
