"""Localizer names, checkpoints and their errors (localizer.registry)."""

import pytest

from errors import CvloopError
from localizer.registry import make_localizer


def test_registry():
    assert make_localizer("classical").name == "classical"
    with pytest.raises(CvloopError, match="unknown localizer"):
        make_localizer("telepathy")
