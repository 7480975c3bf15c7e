"""Benchmarks: each measures, prints, and writes its figures to BENCHMARKS.md (never typed in)."""
