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
