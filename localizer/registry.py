"""Localizers by name: ``make_localizer("classical")``."""

from __future__ import annotations

from localizer.base import Localizer, OdometryOnly, Oracle
from sim.errors import CvloopError

NAMES = ("odometry", "oracle", "classical")


def make_localizer(name: str, seed: int = 0) -> Localizer:
    if name == "odometry":
        return OdometryOnly()
    if name == "oracle":
        return Oracle(seed=seed)
    if name == "classical":
        from localizer.classical import ClassicalMatcher

        return ClassicalMatcher()
    raise CvloopError(f"unknown localizer {name!r}; known: {list(NAMES)}")
