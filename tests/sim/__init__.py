"""Tests of the `sim` package (one file per module)."""
