"""Shared fixtures: every test gets its own circuit cache, so no test depends on another's."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("DIO_BENCH_CACHE", str(tmp_path_factory.mktemp("circuits")))
