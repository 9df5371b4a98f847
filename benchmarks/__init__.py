"""Benchmarks: measured speed/accuracy trades, printed as tables (``make bench``)."""
