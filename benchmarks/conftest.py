"""Benchmarks measure (pytest-benchmark); they never assert a time. Run: pytest benchmarks/"""
