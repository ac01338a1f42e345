"""Localizers by name: ``make_localizer("classical")``."""

from __future__ import annotations

from localizer.base import Localizer, OdometryOnly, Oracle
from sim.errors import CvloopError

NAMES = ("odometry", "oracle", "classical")  # the baselines; "seed", "seed-gp", "seed-nounc" or a .pt path load a model


def make_localizer(name: str, seed: int = 0) -> Localizer:
    if name == "odometry":
        return OdometryOnly()
    if name == "oracle":
        return Oracle(seed=seed)
    if name == "classical":
        from localizer.classical import ClassicalMatcher

        return ClassicalMatcher()
    if name == "lm":
        from localizer.lm import make_lm

        return make_lm()
    if name in ("seed", "seed-gp", "seed-nounc") or name.endswith(".pt"):
        from localizer.seed import make_seed

        return make_seed(name)
    raise CvloopError(f"unknown localizer {name!r}; known: {list(NAMES) + ['seed', 'seed-gp', 'seed-nounc', 'lm']} "
                      "or a checkpoint path (.pt)")
