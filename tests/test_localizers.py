"""Baseline localizers on real renderings."""

import dataclasses
import math

import numpy as np
import pytest

import frames
from localizer.base import OdometryOnly, Oracle, Query
from localizer.classical import ClassicalMatcher
from localizer.registry import make_localizer
from sim.errors import CvloopError
from sim.sensors import GroundCamera, GroundConditions, SatelliteCamera
from sim.world import SolidsBuilder


@pytest.fixture(scope="module")
def flat(small_world):
    """The small world's ground (markings, kerbs, wear) with nothing standing on it."""
    w = dataclasses.replace(small_world, solids=SolidsBuilder().build(), sat_cars=np.zeros((0, 5)),
                            sat_car_colour=np.zeros((0, 3), np.float32))
    return w, GroundCamera(w, conditions=GroundConditions(tilt_sigma_deg=0.0)), SatelliteCamera(w)


def _on_a_lane(world, k=3):
    lane = list(world.network.edges.values())[k].lanes[0]
    p0, p1 = lane.shape[0], lane.shape[-1]
    return p0 + 0.5 * (p1 - p0), math.atan2(*(p1 - p0)[::-1])


def test_classical_recovers_a_known_offset_on_flat_ground(flat):
    world, cam, sat = flat
    for k in (1, 3, 5):
        xy, yaw = _on_a_lane(world, k)
        g = cam.render(xy, yaw, rng=np.random.default_rng(k)).image
        prior = xy + np.array([2.0, -1.5])
        tile, geo = sat.tile(prior, 512)
        q = Query(g, tile, geo, prior, yaw + math.radians(3.0), cam.K, cam.mount, 20.0, 10.0)
        fix = ClassicalMatcher().localize(q)
        lon, lat, head = frames.pose_errors(fix.xy, fix.yaw_rad, xy, yaw)
        assert abs(lat) < 0.5 and abs(head) < 1.0
        assert fix.prob is not None and fix.prob.shape == tile.shape[:2] and fix.prob.sum() == pytest.approx(1.0, 1e-4)
        assert 0.0 <= fix.confidence <= 1.0


def test_oracle_and_odometry(flat):
    world, cam, sat = flat
    xy, yaw = _on_a_lane(world)
    tile, geo = sat.tile(xy + 3.0, 256)
    q = Query(np.zeros((128, 512, 3), np.uint8), tile, geo, xy + 3.0, yaw, cam.K, cam.mount, truth=(xy, yaw))
    fix = Oracle(sigma_m=0.1, sigma_deg=0.1).localize(q)
    assert np.linalg.norm(fix.xy - xy) < 0.5 and fix.confidence == 1.0
    none = OdometryOnly().localize(q)
    assert np.allclose(none.xy, q.prior_xy) and none.confidence == 0.0
    with pytest.raises(ValueError):
        Oracle().localize(dataclasses.replace(q, truth=None))


def test_registry():
    assert make_localizer("classical").name == "classical"
    with pytest.raises(CvloopError, match="unknown localizer"):
        make_localizer("telepathy")
