"""Estimate updates: replace the estimate with each accepted fix, or fuse fixes over time in a filter.

Both implement :class:`Fusion`: ``reset(pose)`` at the known start, ``predict(increment)`` with each
odometry step, ``update(fix)`` with each accepted fix, and ``pose`` for the current estimate.

* :class:`Replace` — the estimate becomes the fix (the paper's single-frame setting).
* :class:`ParticleFilter` — every fix is weighed (the loop's confidence gate is for Replace): particles over
  (x, y, yaw) plus each particle's own wheel-speed scale error and gyro bias. The process model is the
  odometry preset's noise model (what a datasheet says), run per particle; while the wheels stand still (a red
  light) a car cannot turn, so the gyro's reading is taken as a measurement of its bias instead of a rotation
  (a zero angular rate update: without it a 60 s stop turned the heading by the bias times 60 s, 3 deg for the
  consumer gyro, and the drive after it went off sideways). The measurement model is the localizer's
  probability map on the tile grid (smoothed by ``FilterParams.map_sigma_m``, 1.0 m for the seed's 0.8 m
  cells, or by what the fix asks, ``Fix.map_sigma_m``: 0.5 m for the sharper maps of localizer.combined;
  normalised to its peak) times a Gaussian on the fix's heading, as one inlier term beside an outlier floor:
  ``floor + (1 - floor) * map(x) * gauss(yaw)``. A fix is right or wrong as a whole (a wrong place comes with
  a wrong heading), so a fix whose map misses every particle says nothing about their headings either; floored
  separately (``FilterParams.joint = False``), a run of such fixes can drag the heading and the cloud off the
  road for good (docs/findings.md). Fixes told the heading within the heading Gaussian's width of the filter's
  own (the shipped scenarios' +-1 deg) answer with that heading handed back, so their headings are not weighed
  (``FilterParams.weigh_heading``, set by :func:`make_fusion`). A fix with zero confidence is no answer and
  leaves the weights as they are; any other fix is weighed by its map as it is (``FilterParams.temper`` raises
  the likelihood to the fix's confidence instead, ``L ** c``, which flattens low-confidence maps). A map that
  is long along the road (the longitudinal ambiguity of single fixes) narrows to a point as the road turns and
  as later fixes intersect it with the odometry's motion.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np

import frames
from interfaces import Fix, Pose
from sim.odometry import OdometryParams, OdometryStep, apply_increment


class FusionMode(enum.StrEnum):
    """How fixes reach the estimate: each accepted fix replaces it (:class:`Replace`), or a particle filter
    weighs every fix (:class:`ParticleFilter`)."""

    REPLACE = "replace"
    FILTER = "filter"


class Replace:
    """The estimate is dead-reckoned and replaced by every accepted fix."""

    def reset(self, pose: Pose, rng: np.random.Generator | None = None) -> None:
        self._pose = pose.copy()

    @property
    def pose(self) -> Pose:
        return self._pose.copy()

    def predict(self, inc: OdometryStep, dt_s: float) -> None:
        self._pose = Pose(*apply_increment(self._pose.xy, self._pose.yaw_rad, inc))

    def update(self, fix: Fix) -> None:
        self._pose = Pose(np.asarray(fix.xy, float).copy(), float(frames.wrap_pi(fix.yaw_rad)))


@dataclass(frozen=True)
class FilterParams:
    n_particles: int = 1000
    init_sigma_m: float = 0.3  # spread of the particles around the known start pose
    init_sigma_deg: float = 0.3
    process_inflation: float = 2.0  # the process noise is the preset's times this (robustness)
    map_sigma_m: float = 1.0  # the probability map is smoothed with this Gaussian before use (see fix_map_sigma)
    fix_sigma_m: float = 2.0  # a fix without a map is a Gaussian of this width
    yaw_sigma_deg: float = 2.0  # the fix's heading as a Gaussian of this width
    floor: float = 0.05  # likelihood anywhere the fix says nothing (outlier robustness)
    resample_ess: float = 0.5  # resample when the effective sample size falls under this fraction
    roughen_m: float = 0.05  # jitter added to resampled particles
    roughen_deg: float = 0.05
    roughen_bias_dps: float = 0.002  # jitter of the gyro bias after a resampling at rest (stopped_update)
    temper: bool = False  # raise each fix's likelihood to its confidence (L ** c) rather than taking it whole
    joint: bool = True  # one outlier floor for the fix as a whole; False: position and heading floored apart
    # Zero angular rate update: while the wheels stand still a car cannot turn, so the gyro's reading is
    # its bias plus noise. The particles then keep their headings and are weighed by how well their
    # bias hypothesis explains the reading; False integrates the gyro at a stop as while driving.
    stopped_update: bool = True
    # Weigh each fix's heading (the Gaussian above). Off where the fixes are told the heading within a
    # range no wider than that Gaussian around the filter's own (see make_fusion): their heading is then
    # the filter's, handed back, and weighing it counts the filter's belief twice.
    weigh_heading: bool = True
    # Smooth a fix's map by the fix's own Fix.map_sigma_m where it gives one (False: map_sigma_m for all).
    fix_map_sigma: bool = True


class ParticleFilter:
    """Particles (x, y, yaw, scale error, gyro bias) predicted with odometry, weighted by fixes."""

    def __init__(self, odometry: OdometryParams, params: FilterParams = FilterParams()) -> None:
        self.odo, self.p = odometry, params

    def reset(self, pose: Pose, rng: np.random.Generator) -> None:
        p, n = self.p, self.p.n_particles
        self.rng = rng
        self.xy = np.asarray(pose.xy, float) + rng.normal(0.0, p.init_sigma_m, (n, 2))
        self.yaw = pose.yaw_rad + rng.normal(0.0, math.radians(p.init_sigma_deg), n)
        # Each particle's hypothesis of the episode's wheel-scale error and gyro bias (the sensor's range).
        self.scale = rng.uniform(-1.5, 1.5, n) * self.odo.scale_error
        self.bias = rng.uniform(-1.5, 1.5, n) * math.radians(self.odo.gyro_bias_dps)
        self.w = np.full(n, 1.0 / n)
        self._pose = None

    # -- process ---------------------------------------------------------------------------------
    def predict(self, inc: OdometryStep, dt_s: float) -> None:
        o, k, n, rng = self.odo, self.p.process_inflation, self.p.n_particles, self.rng
        self.bias += math.radians(o.bias_walk_dps_per_sqrt_s) * math.sqrt(dt_s) * k * rng.standard_normal(n)
        moving = abs(inc.forward_m) > 0.0
        if not moving and self.p.stopped_update and dt_s > 0.0:
            self._stopped(inc.yaw_rad / dt_s)
            return
        d = np.hypot(inc.forward_m, inc.left_m)
        if moving:
            d = d / (1.0 + self.scale) + o.speed_noise_mps * dt_s * k * rng.standard_normal(n)
        dyaw = inc.yaw_rad - self.bias * dt_s + math.radians(o.yaw_rate_noise_dps) * dt_s * k * rng.standard_normal(n)
        mid = self.yaw + 0.5 * dyaw
        chord = math.atan2(inc.left_m, inc.forward_m) - 0.5 * inc.yaw_rad if moving else 0.0
        self.xy += np.stack([np.cos(mid + chord), np.sin(mid + chord)], 1) * np.asarray(d).reshape(-1, 1)
        self.yaw = frames.wrap_pi(self.yaw + dyaw)
        self._pose = None

    def _stopped(self, measured_rate: float) -> None:
        """A step with the wheels at rest (see ``FilterParams.stopped_update``): the true yaw rate is
        zero, the measured one ``measured_rate`` [rad/s] is the gyro's bias plus its white noise."""
        sigma = math.radians(self.odo.yaw_rate_noise_dps) * self.p.process_inflation
        w = self.w * np.exp(-0.5 * ((measured_rate - self.bias) / sigma) ** 2)
        total = float(w.sum())
        if total > 0.0:  # a reading no particle explains leaves the weights
            self.w = w / total
            if self.ess() < self.p.resample_ess * self.p.n_particles:
                self._resample(at_rest=True)
        self._pose = None

    # -- measurement -----------------------------------------------------------------------------
    def likelihood(self, fix: Fix) -> np.ndarray:
        """[n] in [floor, 1]: the fix's likelihood at each particle (see the module's docstring)."""
        place = self._position_inlier(fix)
        if not self.p.weigh_heading:
            return self._floored(place)
        heading = self._heading_inlier(fix)
        if self.p.joint:
            return self._floored(place * heading)
        return self._floored(place) * self._floored(heading)

    def _floored(self, inlier: np.ndarray) -> np.ndarray:
        return self.p.floor + (1.0 - self.p.floor) * np.clip(inlier, 0.0, 1.0)

    def _position_inlier(self, fix: Fix) -> np.ndarray:
        """[n]: the (smoothed, peak-normalised) map at each particle (a Gaussian around a fix without one)."""
        p = self.p
        if fix.prob is None or fix.tile_geo is None or not np.any(fix.prob > 0):
            d2 = ((self.xy - np.asarray(fix.xy, float)) ** 2).sum(1)
            lik = np.exp(-0.5 * d2 / p.fix_sigma_m ** 2)
        else:
            geo = fix.tile_geo
            own = fix.map_sigma_m if p.fix_map_sigma else None
            sig_px = (p.map_sigma_m if own is None else own) / geo.m_per_px
            m = np.asarray(fix.prob, np.float32)
            m = cv2.GaussianBlur(m, (0, 0), sig_px) if sig_px > 0 else m.copy()
            m /= max(float(m.max()), 1e-12)
            uv = geo.uv_from_xy(self.xy).astype(np.float32)
            lik = cv2.remap(m, uv[:, :1].copy(), uv[:, 1:].copy(), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0.0).ravel().astype(float)
        return lik

    def _heading_inlier(self, fix: Fix) -> np.ndarray:
        d = frames.wrap_pi(self.yaw - fix.yaw_rad)
        return np.exp(-0.5 * (d / math.radians(self.p.yaw_sigma_deg)) ** 2)

    def update(self, fix: Fix) -> None:
        c = float(np.clip(fix.confidence, 0.0, 1.0))
        if c <= 0.0:
            return  # no answer
        lik = self.likelihood(fix)
        if self.p.temper:
            lik = lik ** c
        w = self.w * lik
        self.w = w / w.sum()
        if self.ess() < self.p.resample_ess * self.p.n_particles:
            self._resample()
        self._pose = None

    def ess(self) -> float:
        return float(1.0 / np.sum(self.w ** 2))

    def _resample(self, at_rest: bool = False) -> None:
        """Systematic resampling, then a little jitter so that copies separate: in the pose, or at rest
        (the bias readings of a stop, which say nothing about the pose) in the gyro bias alone."""
        n, rng = self.p.n_particles, self.rng
        c = np.cumsum(self.w)
        c[-1] = 1.0
        idx = np.searchsorted(c, (rng.random() + np.arange(n)) / n)
        self.xy, self.yaw = self.xy[idx], self.yaw[idx]
        self.scale, self.bias = self.scale[idx], self.bias[idx]
        if at_rest:
            self.bias = self.bias + rng.normal(0.0, math.radians(self.p.roughen_bias_dps), n)
        else:
            self.xy = self.xy + rng.normal(0.0, self.p.roughen_m, (n, 2))
            self.yaw = frames.wrap_pi(self.yaw + rng.normal(0.0, math.radians(self.p.roughen_deg), n))
        self.w = np.full(n, 1.0 / n)

    # -- read-out --------------------------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        if self._pose is None:
            xy = self.w @ self.xy
            yaw = math.atan2(float(self.w @ np.sin(self.yaw)), float(self.w @ np.cos(self.yaw)))
            self._pose = Pose(xy, yaw)
        return self._pose.copy()

    def spread_m(self) -> float:
        """Weighted RMS distance of the particles from the estimate [m]."""
        d2 = ((self.xy - self.pose.xy) ** 2).sum(1)
        return float(math.sqrt(self.w @ d2))


def make_fusion(mode: FusionMode, odometry: OdometryParams, n_particles: int = 1000,
                stated_rotation_deg: float | None = None):
    """The fusion of ``mode``. ``stated_rotation_deg``: the heading range (full width) each fix is told
    around the filter's estimate; at +-(FilterParams.yaw_sigma_deg) or narrower the filter does not
    weigh the fixes' headings (``FilterParams.weigh_heading``): a localizer told the heading that narrowly
    hands the filter's own back (docs/findings.md, "The prior a filtered fix is told")."""
    try:
        mode = FusionMode(mode)
    except ValueError:
        raise ValueError(f"unknown fusion mode {mode!r}; known: {[m.value for m in FusionMode]}") from None
    if mode is FusionMode.REPLACE:
        return Replace()
    weigh = stated_rotation_deg is None or 0.5 * stated_rotation_deg > FilterParams.yaw_sigma_deg
    return ParticleFilter(odometry, FilterParams(n_particles=n_particles, weigh_heading=weigh))
