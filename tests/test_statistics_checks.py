"""The decision procedure checked on real rows (docs/statistics.md): the A/A false-positive
rate, regenerated from the committed export and held to the plan's level."""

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


def test_the_committed_statistics_page_regenerates_byte_for_byte():
    assert checks.page(export.read(EXPORT)) == DOC.read_text()


def test_the_aa_false_positive_rate_is_at_most_the_level_in_every_family():
    rates = checks.aa_rates(export.read(EXPORT))
    assert len(rates) == 2 * len(checks.AA_ROOMS)  # every 8x8 room, both compared metrics
    assert (rates["pairs"] == 10).all()
    assert _within_level(rates), rates


def test_the_aa_check_catches_a_test_that_decides_too_often(monkeypatch):
    # a signed-rank p halved (a one-sided test reported as two-sided) must fail the check
    real = stats.signed_rank_p
    monkeypatch.setattr(stats, "signed_rank_p", lambda a, b: real(a, b) / 2)
    rates = checks.aa_rates(export.read(EXPORT), splits=500)
    assert not _within_level(rates)
