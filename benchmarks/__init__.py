"""Commands, metrics, reports: the ``cvloop`` console script lives in :mod:`benchmarks.cli`."""
