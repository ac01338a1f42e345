"""Odometry model: exact without noise, drifting with it, seeded, presets with stated units."""

import math

import numpy as np
import pytest

import frames
from errors import CvloopError
from sim.odometry import PRESETS, OdometrySensor, apply_increment, increment, odometry_params, true_motion


def _circle(n=600, dt=0.1, v=10.0, r=50.0):
    t = np.arange(n) * dt
    ang = v / r * t
    xy = np.column_stack([r * np.sin(ang), r - r * np.cos(ang)])
    return xy, ang, dt


def _dead_reckon(preset, seed=0):
    xy, yaw, dt = _circle()
    sensor = OdometrySensor(odometry_params(preset), np.random.default_rng(seed))
    sensor.reset()
    p, h = xy[0].copy(), float(yaw[0])
    for i in range(1, len(xy)):
        v, w = true_motion(xy[i - 1], yaw[i - 1], xy[i], yaw[i], dt)
        p, h = apply_increment(p, h, sensor.measure(v, w, dt))
    return np.linalg.norm(p - xy[-1]), abs(float(frames.wrap_deg(math.degrees(h - yaw[-1]))))


def test_noise_free_odometry_follows_a_circle():
    pos, head = _dead_reckon("perfect")
    assert pos < 1e-6 and head < 1e-9


def test_presets_drift_in_order_and_are_seeded():
    drift = {p: _dead_reckon(p)[0] for p in ("good", "consumer", "poor")}
    assert 0 < drift["good"] < drift["consumer"] < drift["poor"]
    assert _dead_reckon("consumer", 3) == _dead_reckon("consumer", 3)
    assert _dead_reckon("consumer", 3) != _dead_reckon("consumer", 4)


def test_increment_closed_form():
    inc = increment(10.0, math.radians(90.0), 1.0)  # a quarter turn at 10 m/s for 1 s: chord at 45 deg
    assert inc.forward_m == pytest.approx(10 * math.cos(math.pi / 4))
    assert inc.left_m == pytest.approx(10 * math.sin(math.pi / 4))
    assert inc.yaw_rad == pytest.approx(math.pi / 2)


def test_unknown_preset():
    assert set(PRESETS) >= {"good", "consumer", "poor"}
    with pytest.raises(CvloopError, match="unknown odometry preset"):
        odometry_params("psychic")
