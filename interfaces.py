"""The records that cross between the loop, the localizers and the benchmarks: one pose, one query, one fix.

A leaf beside :mod:`frames` (it imports numpy and frames only), so that ``sim`` (which must not import
``localizer``) and every localizer, the package's or anyone's, share the same types:

* :class:`Pose` — a planar pose in the world frame (x, y [m], yaw [rad]; :mod:`frames`' conventions).
* :class:`Query` — what a localizer may look at for one fix: the ground image, the satellite tile and its
  georeference, the prior, the camera, the prior's stated widths and the sim time. It never carries the
  ground truth: the benchmark keeps that (the oracle upper bound gets it through a path of its own,
  :class:`localizer.base.Privileged`).
* :class:`Fix` — a localizer's answer: a world pose, a confidence and, optionally, a probability map on
  the query's tile grid. The loop consumes the same record (its fusion reads the map on ``tile_geo``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import frames


@dataclass
class Pose:
    """World-frame pose: ``xy`` [2] m, ``yaw_rad`` (counter-clockwise from east)."""

    xy: np.ndarray
    yaw_rad: float

    def copy(self) -> "Pose":
        return Pose(np.asarray(self.xy, float).copy(), float(self.yaw_rad))


@dataclass(frozen=True)
class Query:
    """Everything a localizer may look at for one fix (no ground truth)."""

    ground: np.ndarray  # [H, W, 3] uint8 RGB
    tile: np.ndarray  # [S, S, 3] uint8 RGB, north-up, centred on tile_geo.center_xy
    tile_geo: frames.TileGeoref
    prior_xy: np.ndarray  # [2] m
    prior_yaw_rad: float
    intrinsics: frames.Intrinsics
    mount: frames.CameraMount  # nominal mount (per-frame tilt jitter is unknown to the localizer)
    search_range_m: float = 40.0  # the truth lies within prior +- search_range_m / 2 (east, north)
    rotation_range_deg: float = 20.0  # ... and within prior yaw +- rotation_range_deg / 2
    time_s: float = 0.0  # the simulation time of the ground image [s] (0 for single queries)

    @property
    def prior(self) -> Pose:
        return Pose(np.asarray(self.prior_xy, float).copy(), float(self.prior_yaw_rad))


@dataclass(frozen=True)
class Fix:
    """A localizer's answer to one query, and what the loop's fusion consumes."""

    xy: np.ndarray  # [2] m, world frame
    yaw_rad: float
    confidence: float  # [0, 1]
    prob: np.ndarray | None = None  # [S, S] float on the tile grid of the query (sums to 1), or None
    extras: dict = field(default_factory=dict)  # anything the localizer wants recorded beside the fix
    # How much a consumer of ``prob`` should smooth it [m] (the particle filter: sim.fusion); None: its own.
    map_sigma_m: float | None = None
    tile_geo: frames.TileGeoref | None = None  # the grid of ``prob``; the loop fills in the query's


def fix_problem(fix, tile_shape: tuple[int, ...]) -> str | None:
    """Why ``fix`` is not a usable answer to a query whose tile is ``tile_shape`` ([S, S, ...]), or None:
    not a Fix, a pose that is not finite, a confidence outside [0, 1], a map of another shape than the
    tile's, not finite, negative somewhere or with no mass."""
    if not isinstance(fix, Fix):
        return f"returned {type(fix).__name__}, not a Fix"
    xy = np.asarray(fix.xy, dtype=float)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        return f"a fix position {np.asarray(fix.xy).tolist()} (needs two finite metres)"
    try:
        yaw, conf = float(fix.yaw_rad), float(fix.confidence)
    except (TypeError, ValueError):
        return "a fix heading or confidence that is not a number"
    if not math.isfinite(yaw):
        return f"a fix heading of {yaw}"
    if not 0.0 <= conf <= 1.0:
        return f"a confidence of {conf} (needs 0..1)"
    if fix.prob is not None:
        prob = np.asarray(fix.prob)
        if prob.shape != tuple(tile_shape[:2]):
            return f"a probability map of shape {list(prob.shape)} on a tile of {list(tile_shape[:2])}"
        if not np.all(np.isfinite(prob)) or float(prob.min()) < 0.0 or float(prob.sum()) <= 0.0:
            return "a probability map that is not finite, negative somewhere or empty"
    return None
