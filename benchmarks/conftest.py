"""Benchmarks measure (pytest-benchmark); they never assert a time. Run: pytest benchmarks/

The nightly compares them with this processor's JSON in ``benchmarks/baseline/oracle/``
(``dio-bench nightly``).
Its test hook: ``DIO_BENCH_SLOW_ORACLE=SECONDS`` adds that much to every oracle query, so that
one can see the regression check fail on a slowed oracle.
"""

from __future__ import annotations

import os
import time

import pytest


@pytest.fixture(autouse=True, scope="session")
def _slowed_oracle():
    delay = float(os.environ.get("DIO_BENCH_SLOW_ORACLE") or 0)
    if delay <= 0:
        yield
        return
    from dio_bench.oracle import Oracle

    saved = Oracle.query, Oracle.query_batch

    def slowed(fn):
        def call(self, *args, **kwargs):
            time.sleep(delay)
            return fn(self, *args, **kwargs)
        return call

    Oracle.query, Oracle.query_batch = slowed(Oracle.query), slowed(Oracle.query_batch)
    try:
        yield
    finally:
        Oracle.query, Oracle.query_batch = saved
