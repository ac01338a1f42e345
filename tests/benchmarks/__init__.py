"""Tests of the `benchmarks` package (one file per module)."""
