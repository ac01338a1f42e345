"""The localizer protocol: a query (ground image, tile, prior, camera) in, a fix (pose, map, confidence) out.

Every localizer — the baselines here and the seed model — implements :class:`Localizer`. Poses are
world-frame (x, y [m], yaw [rad]) in the conventions of :mod:`frames`; the probability map lies on
the tile's pixel grid.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

import frames


@dataclass(frozen=True)
class Query:
    """Everything a localizer may look at for one fix.

    ``truth`` is filled in by the benchmark for the ``oracle`` upper bound only; a real localizer
    never reads it.
    """

    ground: np.ndarray  # [H, W, 3] uint8 RGB
    tile: np.ndarray  # [S, S, 3] uint8 RGB, north-up, centred on tile_geo.center_xy
    tile_geo: frames.TileGeoref
    prior_xy: np.ndarray  # [2] m
    prior_yaw_rad: float
    intrinsics: frames.Intrinsics
    mount: frames.CameraMount  # nominal mount (per-frame tilt jitter is unknown to the localizer)
    search_range_m: float = 40.0  # the truth lies within prior +- search_range_m / 2 (east, north)
    rotation_range_deg: float = 20.0  # ... and within prior yaw +- rotation_range_deg / 2
    truth: tuple[np.ndarray, float] | None = None


@dataclass
class Fix:
    xy: np.ndarray  # [2] m
    yaw_rad: float
    confidence: float  # [0, 1]
    prob: np.ndarray | None = None  # [S, S] float32 on the tile grid (sums to 1), or None
    extras: dict = field(default_factory=dict)
    # How much a consumer of ``prob`` should smooth it [m] (the particle filter: sim.fusion); None:
    # the consumer's own default.
    map_sigma_m: float | None = None


class Localizer(Protocol):
    name: str

    def localize(self, q: Query) -> Fix: ...


class OdometryOnly:
    """Never corrects: returns the prior with zero confidence (every fix is rejected)."""

    name = "odometry"

    def localize(self, q: Query) -> Fix:
        return Fix(np.asarray(q.prior_xy, float).copy(), float(q.prior_yaw_rad), 0.0)


class Oracle:
    """The truth plus Gaussian noise: the upper bound of what a fix can do."""

    name = "oracle"

    def __init__(self, sigma_m: float = 0.3, sigma_deg: float = 0.3, seed: int = 0) -> None:
        self.sigma_m = sigma_m
        self.sigma_rad = np.radians(sigma_deg)
        self.rng = np.random.default_rng([seed, 77])

    def localize(self, q: Query) -> Fix:
        if q.truth is None:
            raise ValueError("the oracle needs the query's truth")
        xy, yaw = q.truth
        noisy = np.asarray(xy, float) + self.rng.normal(0.0, self.sigma_m, 2)
        prob = np.zeros(q.tile.shape[:2], np.float32)
        u, v = np.round(q.tile_geo.uv_from_xy(noisy)).astype(int)
        if 0 <= v < prob.shape[0] and 0 <= u < prob.shape[1]:
            prob[v, u] = 1.0
        return Fix(noisy, float(frames.wrap_pi(yaw + self.rng.normal(0.0, self.sigma_rad))), 1.0, prob)
