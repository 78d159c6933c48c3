"""Benchmarks: side-by-side measurements in one run, written as JSON (``python -m benchmarks``)."""
