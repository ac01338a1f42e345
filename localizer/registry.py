"""Localizers by name: ``make_localizer("classical")``."""

from __future__ import annotations

from localizer.base import Localizer, OdometryOnly, Oracle
from sim.errors import CvloopError

NAMES = ("odometry", "oracle", "classical")  # the baselines; "seed", "seed-gp", "seed-nounc" or a .pt path load a model


def make_localizer(name: str, seed: int = 0) -> Localizer:
    """The localizer ``name``; ``A+B`` (e.g. ``seed+classical``) multiplies its members' maps
    (:class:`localizer.combined.MapProduct`), each smoothed by its ``map_smoothing_m`` (default 0.5 m)."""
    if "+" in name:
        from localizer.combined import MapProduct

        members = [make_localizer(part.strip(), seed) for part in name.split("+")]
        return MapProduct(members, [float(getattr(m, "map_smoothing_m", 0.5)) for m in members])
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
                      "or a checkpoint path (.pt), or two or more joined by '+' (seed+classical)")
