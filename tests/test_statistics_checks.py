"""The decision procedure checked on real rows (docs/statistics.md): the A/A false-positive
rate, held to the plan's level, and the coverage of every kind of interval the pages show, at
every n it is shown for; the page regenerated from the committed export byte for byte."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dio_bench import export
from dio_bench.experiments.analysis import plan
from dio_bench.report import checks, stats

ROOT = Path(__file__).resolve().parents[1]
EXPORT = ROOT / "leaderboards" / "trials.csv"
DOC = ROOT / "docs" / "statistics.md"
LEVEL = float(plan().rules("leaderboard")["level"])

pytestmark = pytest.mark.skipif(not EXPORT.exists(), reason="no committed export")


def _within_level(rates) -> bool:
    # at most the level, up to 3 Monte Carlo standard errors of the level itself
    return bool((rates["rate"] <= LEVEL + 3 * np.sqrt(LEVEL * (1 - LEVEL) / rates["splits"])).all())


@pytest.fixture(scope="module")
def rows():
    return export.read(EXPORT)


@pytest.fixture(scope="module")
def coverage(rows):
    return checks.coverage(rows)


def test_the_committed_statistics_page_regenerates_byte_for_byte(rows, coverage):
    assert checks.page(rows, cov=coverage) == DOC.read_text()


def test_every_interval_shown_covers_at_every_n_it_is_shown_for(coverage):
    # the rule the pages apply is the one the simulation gives ...
    assert checks.shown_from(coverage) == stats.SHOWN_FROM
    # ... so every kind covers at least the required share wherever a page shows it
    for kind, start in stats.SHOWN_FROM.items():
        rows = coverage[coverage["kind"] == kind]
        assert not rows.empty, kind
        shown = rows[rows["n"] >= start] if start is not None else rows.iloc[:0]
        assert (shown["rate"] >= stats.REQUIRED_COVERAGE).all(), shown
        assert (shown["shown"] > 0).all()


def test_below_its_start_a_cell_shows_no_interval():
    x = np.arange(9.0)  # 9 distinct seeds: the IQM's interval starts at 10
    assert np.isnan(stats.iqm(x).low) and stats.iqm(x).cell("{:.1f}") == "4.0 n=9"
    assert not np.isnan(stats.iqm(np.arange(10.0)).low)
    assert np.isnan(stats.paired_difference(np.arange(20.0), np.zeros(20)).low)  # never
    # equal values: no interval of zero width, at any n
    assert np.isnan(stats.iqm(np.ones(20)).low)


def test_the_aa_false_positive_rate_is_at_most_the_level_in_every_family(rows):
    rates = checks.aa_rates(rows)
    assert len(rates) == 2 * len(checks.AA_ROOMS)  # every 8x8 room, both compared metrics
    assert (rates["pairs"] == 10).all()
    assert _within_level(rates), rates


def test_the_aa_check_catches_a_test_that_decides_too_often(monkeypatch, rows):
    # a signed-rank p halved (a one-sided test reported as two-sided) must fail the check
    real = stats.signed_rank_p
    monkeypatch.setattr(stats, "signed_rank_p", lambda a, b: real(a, b) / 2)
    rates = checks.aa_rates(rows, splits=500)
    assert not _within_level(rates)

