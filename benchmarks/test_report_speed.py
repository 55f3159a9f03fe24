"""The signed-rank test on tied pairs, dio-bench's against scipy's own call (the pages and the
paper's report run several hundred; counts of crashes at few seeds tie often)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from dio_bench.report.stats import signed_rank_p


@pytest.fixture(scope="module")
def tied_pairs():
    # 10 seeds of integer counts: ties and zeros, the case scipy answers by permutation
    a, b = np.random.default_rng(0).integers(0, 4, size=(2, 10)).astype(float)
    return a, b


def test_signed_rank_p_tied(benchmark, tied_pairs):
    benchmark(signed_rank_p, *tied_pairs)


def test_scipy_wilcoxon_tied(benchmark, tied_pairs):
    a, b = tied_pairs
    benchmark(stats.wilcoxon, a - b, zero_method="zsplit", alternative="two-sided")


# The pages' power statements: every finding quotes the seeds that would detect its shift, a
# scan of seed counts up to MAX_SEEDS that is most of a page's time when it finds none
@pytest.fixture(scope="module")
def shifts():
    rng = np.random.default_rng(1)
    return [(rng.uniform(0.001, 2), rng.uniform(0.1, 3), int(rng.integers(1, 30)))
            for _ in range(20)]


def test_seeds_needed(benchmark, shifts):
    from dio_bench.report.stats import seeds_needed

    benchmark(lambda: [seeds_needed(*s) for s in shifts])


def test_pages_of_the_committed_export(benchmark, tmp_path):
    """Every page of leaderboards/trials.csv (no figures): what `dio-bench leaderboard` and
    the committed-pages test spend."""
    from pathlib import Path

    from dio_bench import export
    from dio_bench.report.publish import publish

    rows = export.read(Path(__file__).resolve().parents[1] / "leaderboards" / "trials.csv")
    benchmark.pedantic(publish, args=(rows, tmp_path, False), rounds=1, iterations=1)
