"""Tests of the `localizer` package (one file per module)."""
