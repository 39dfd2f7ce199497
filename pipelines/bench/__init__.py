"""Benchmarks: each module prints a table and writes JSON under build/bench/ (``make bench-*``)."""
