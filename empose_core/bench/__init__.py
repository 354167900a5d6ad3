"""Benchmarks behind ``empose bench SUITE``: each suite module returns a JSON-ready dict and formats it as a table.

Timings are shown, never asserted in tests. Suites: ``lbs`` (:mod:`empose_core.bench.lbs`).
"""
