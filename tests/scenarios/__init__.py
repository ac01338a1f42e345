"""Tests of the `scenarios` package (one file per module)."""
