"""Drifting odometry: dead reckoning from the ego's true motion through a noisy wheel and gyro model.

Per step of ``dt`` seconds, from the true motion (speed v [m/s] along the heading, yaw rate w [rad/s]):

    v_meas = v * (1 + scale_error) + N(0, speed_noise_mps)
    b      = b + N(0, bias_walk_dps_per_sqrt_s * sqrt(dt))          (gyro bias random walk)
    w_meas = w + b + N(0, yaw_rate_noise_dps)

with v_meas = 0 while the vehicle stands still (wheel encoders do not tick; the gyro still drifts),
and a pose integrates (v_meas, w_meas) as a chord at the mid-step heading (:func:`apply_increment`).
Angles in the presets are in degrees per second for readability; the model converts once. Seeded
through ``numpy`` generators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import frames
from errors import CvloopError


@dataclass(frozen=True)
class OdometryParams:
    """Noise model of the wheel-speed sensor and the gyro (units in the names)."""

    scale_error: float = 0.01  # wheel-speed scale error, fraction (drawn once per episode, +-)
    speed_noise_mps: float = 0.05  # white noise on the measured speed, per step
    gyro_bias_dps: float = 0.05  # initial gyro bias magnitude (drawn once, +-) [deg/s]
    bias_walk_dps_per_sqrt_s: float = 0.002  # gyro bias random walk [deg/s / sqrt(s)]
    yaw_rate_noise_dps: float = 0.1  # white noise on the measured yaw rate, per step [deg/s]


PRESETS: dict[str, OdometryParams] = {
    "perfect": OdometryParams(0.0, 0.0, 0.0, 0.0, 0.0),
    "good": OdometryParams(0.003, 0.02, 0.01, 0.0005, 0.03),
    "consumer": OdometryParams(0.01, 0.05, 0.05, 0.002, 0.1),
    "poor": OdometryParams(0.03, 0.15, 0.2, 0.01, 0.3),
}


def odometry_params(preset: str | OdometryParams) -> OdometryParams:
    if isinstance(preset, OdometryParams):
        return preset
    try:
        return PRESETS[preset]
    except KeyError:
        raise CvloopError(f"unknown odometry preset {preset!r}; known: {sorted(PRESETS)}") from None


@dataclass
class OdometryStep:
    """What the odometry measured over one step, in the vehicle frame at the step's start."""

    forward_m: float
    left_m: float
    yaw_rad: float

    def as_array(self) -> np.ndarray:
        return np.array([self.forward_m, self.left_m, self.yaw_rad])


@dataclass
class OdometrySensor:
    """Wheel-speed and gyro measurements of the true motion; ``reset`` draws the episode's errors."""

    params: OdometryParams
    rng: np.random.Generator
    scale: float = 0.0
    bias_rad_s: float = 0.0

    def reset(self) -> None:
        p = self.params
        self.scale = p.scale_error * (1.0 if self.rng.random() < 0.5 else -1.0)
        self.bias_rad_s = math.radians(p.gyro_bias_dps) * (1.0 if self.rng.random() < 0.5 else -1.0)

    def measure(self, speed_mps: float, yaw_rate_rad_s: float, dt_s: float, sideslip_mps: float = 0.0) -> OdometryStep:
        """The measured increment over ``dt_s`` of a true motion; advances the bias random walk.

        ``sideslip_mps``: the reference point's sideways speed (the vehicle centre slides in tight
        turns of a bicycle model; the car knows it from its steering angle), scaled like the speed."""
        p = self.params
        self.bias_rad_s += (
            math.radians(p.bias_walk_dps_per_sqrt_s) * math.sqrt(dt_s) * float(self.rng.standard_normal())
        )
        v = speed_mps * (1.0 + self.scale) + p.speed_noise_mps * float(self.rng.standard_normal())
        if abs(speed_mps) < 1e-3:  # standing still: the wheel encoders do not tick (the gyro still drifts)
            v = 0.0
        w = yaw_rate_rad_s + self.bias_rad_s + math.radians(p.yaw_rate_noise_dps) * float(self.rng.standard_normal())
        inc = increment(v, w, dt_s)
        if sideslip_mps and v != 0.0:
            side = sideslip_mps * (1.0 + self.scale) * dt_s
            half = 0.5 * inc.yaw_rad
            inc = OdometryStep(inc.forward_m - side * math.sin(half), inc.left_m + side * math.cos(half), inc.yaw_rad)
        return inc


def increment(speed_mps: float, yaw_rate_rad_s: float, dt_s: float) -> OdometryStep:
    """Vehicle-frame increment of a constant-speed, constant-yaw-rate step (chord at mid heading)."""
    dyaw = yaw_rate_rad_s * dt_s
    d = speed_mps * dt_s
    return OdometryStep(d * math.cos(0.5 * dyaw), d * math.sin(0.5 * dyaw), dyaw)


def true_motion(xy0, yaw0: float, xy1, yaw1: float, dt_s: float) -> tuple[float, float]:
    """(speed along the mid heading [m/s], yaw rate [rad/s]) between two true poses."""
    dyaw = float(frames.wrap_pi(yaw1 - yaw0))
    d = np.asarray(xy1, float) - np.asarray(xy0, float)
    along = float(d @ frames.heading_vector(yaw0 + 0.5 * dyaw))
    return along / dt_s, dyaw / dt_s


def true_sideslip_mps(xy0, yaw0: float, xy1, yaw1: float, dt_s: float) -> float:
    """Sideways speed [m/s] (left +) of the motion between two true poses, across the mid heading."""
    dyaw = float(frames.wrap_pi(yaw1 - yaw0))
    d = np.asarray(xy1, float) - np.asarray(xy0, float)
    return float(d @ frames.heading_vector(yaw0 + 0.5 * dyaw + 0.5 * math.pi)) / dt_s


def apply_increment(xy, yaw_rad: float, inc: OdometryStep) -> tuple[np.ndarray, float]:
    """Compose a pose with a vehicle-frame increment."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    xy = np.asarray(xy, float) + np.array([c * inc.forward_m - s * inc.left_m, s * inc.forward_m + c * inc.left_m])
    return xy, float(frames.wrap_pi(yaw_rad + inc.yaw_rad))
