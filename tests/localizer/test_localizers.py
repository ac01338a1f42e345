"""Baseline localizers on real renderings."""

import dataclasses
import math

import numpy as np
import pytest

import frames
from errors import CvloopError
from localizer.base import Fix, OdometryOnly, Oracle, Pose, Query, ask
from localizer.classical import ClassicalMatcher
from localizer.combined import MapProduct
from localizer.registry import make_localizer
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


def _filter_like_queries(flat):
    """(k, truth xy, truth yaw, query) on two lanes: the prior 1 m off and 0.3 deg off, told +-1 deg."""
    world, cam, sat = flat
    for k in (1, 3):
        xy, yaw = _on_a_lane(world, k)
        g = cam.render(xy, yaw, rng=np.random.default_rng(k)).image
        prior = xy + np.array([0.8, -0.6])
        tile, geo = sat.tile(prior, 512)
        yield k, xy, yaw, Query(g, tile, geo, prior, yaw + math.radians(0.3), cam.K, cam.mount, 40.0, 2.0)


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
    q = Query(np.zeros((128, 512, 3), np.uint8), tile, geo, xy + 3.0, yaw, cam.K, cam.mount)
    fix = ask(Oracle(sigma_m=0.1, sigma_deg=0.1), q, Pose(xy, yaw))
    assert np.linalg.norm(fix.xy - xy) < 0.5 and fix.confidence == 1.0
    none = ask(OdometryOnly(), q, Pose(xy, yaw))
    assert np.allclose(none.xy, q.prior_xy) and none.confidence == 0.0
    with pytest.raises(CvloopError, match="needs the ground truth"):  # the query itself carries none
        Oracle().localize(q)


def test_registry():
    assert make_localizer("classical").name == "classical"
    with pytest.raises(CvloopError, match="unknown localizer"):
        make_localizer("telepathy")


class _Fixed:
    """A member that answers every query with a given map (beside the real members below, for exact maps)."""

    def __init__(self, name, prob, yaw=0.0, smoothing=0.0):
        self.name, self.prob, self.yaw, self.map_smoothing_m = name, prob, yaw, smoothing

    def localize(self, q):
        v, u = np.unravel_index(int(np.argmax(self.prob)), self.prob.shape)
        return Fix(q.tile_geo.xy_from_uv(np.array([u, v], float)), self.yaw, 0.5, self.prob)


def _gauss(geo, centre, sigma_along, sigma_across):
    """A map on ``geo``'s grid: a Gaussian elongated east-west (along a road running east)."""
    v, u = np.mgrid[0:geo.height, 0:geo.width]
    xy = geo.xy_from_uv(np.stack([u.ravel(), v.ravel()], 1).astype(float)) - np.asarray(centre)
    p = np.exp(-0.5 * ((xy[:, 0] / sigma_along) ** 2 + (xy[:, 1] / sigma_across) ** 2)).reshape(geo.height, geo.width)
    return (p / p.sum()).astype(np.float32)


def test_a_map_product_keeps_the_sharp_peak_inside_the_robust_band_and_falls_back_to_it():
    geo = frames.TileGeoref(np.array([100.0, 50.0]), 0.2, 200, 200)
    truth = np.array([103.0, 50.0])
    q = Query(np.zeros((8, 8, 3), np.uint8), np.zeros((200, 200, 3), np.uint8), geo, geo.center_xy, 0.0,
              frames.Intrinsics.kitti_like(), frames.CameraMount())
    band = _Fixed("band", _gauss(geo, truth + [4.0, 0.6], 8.0, 0.8), yaw=0.25)  # robust, coarse, 0.6 m off sideways
    sharp = _gauss(geo, truth, 0.3, 0.2)
    outlier = _gauss(geo, truth + [-9.0, 8.0], 0.3, 0.2)
    both = MapProduct([band, _Fixed("sharp", 0.3 * sharp + 0.7 * outlier)], [1.0, 0.5])
    fix = both.localize(q)
    assert both.name == "band+sharp"
    # The stronger outlier lies outside the band and the band's own peak is 0.6 m off: the product's is by
    # the truth (0.1 m towards the band).
    assert abs(fix.xy[1] - truth[1]) < 0.15 and abs(fix.xy[0] - truth[0]) < 0.3
    assert fix.yaw_rad == 0.25 and fix.prob.sum() == pytest.approx(1.0, 1e-5) and 0.0 < fix.confidence <= 1.0
    assert len(fix.extras["members"]) == 2
    # Its heading is the refining member's where that member's own fix is the product's (the band's otherwise).
    assert MapProduct([band, _Fixed("sharp", sharp, yaw=0.1)], [1.0, 0.5]).localize(q).yaw_rad == 0.1
    # A member whose map misses the band entirely: the band's shape, its peak (0.6 m off) and all.
    lost = MapProduct([band, _Fixed("lost", outlier)], [1.0, 0.5]).localize(q)
    assert abs(lost.xy[1] - (truth[1] + 0.6)) < 0.15 and abs(lost.xy[0] - (truth[0] + 4.0)) < 0.5
    # A member without a map adds nothing.
    alone = MapProduct([band, OdometryOnly()], [1.0, 0.5]).localize(q)
    assert np.array_equal(alone.prob, band.prob)
    with pytest.raises(ValueError):
        MapProduct([band], [1.0])


def test_seed_and_classical_combined_on_a_real_rendering(flat):
    loc = make_localizer("seed+classical")
    assert loc.name == "seed+classical" and [m.map_smoothing_m for m in loc.members] == [1.0, 0.5]
    for k, xy, yaw, q in _filter_like_queries(flat):
        fixes = [m.localize(q) for m in loc.members]
        fix = loc.combine(q, fixes)
        lat = abs(frames.pose_errors(fix.xy, fix.yaw_rad, xy, yaw)[1])
        assert lat < 0.5, (k, lat)
        agrees = np.hypot(*(fixes[1].xy - fix.xy)) <= 2.0
        assert fix.yaw_rad == fixes[1 if agrees else 0].yaw_rad and fix.prob.shape == q.tile.shape[:2]
        assert fix.prob.sum() == pytest.approx(1.0, 1e-4) and 0.0 < fix.confidence <= 1.0


def test_the_classical_fine_window_peaks_across_the_road_at_the_truth(flat):
    m = ClassicalMatcher()
    for k, xy, yaw, q in _filter_like_queries(flat):
        geo = q.tile_geo
        w = m.fine_window(q, 2.0)
        assert w.shape == q.tile.shape[:2] and w.max() == pytest.approx(1.0) and w.min() < 0.01
        v, u = np.mgrid[:w.shape[0], :w.shape[1]]
        cell_xy = geo.xy_from_uv(np.stack([u.ravel(), v.ravel()], 1).astype(float)).reshape(*w.shape, 2)
        from_prior = np.hypot(*(cell_xy - q.prior_xy).transpose(2, 0, 1))
        assert from_prior[w < 1.0].max() < 2.0 + geo.m_per_px  # it says something only near the prior
        # Every along-road row holds the same best value (1): nothing pulls along the road. Where the
        # rows peak, they peak at the truth's lateral position.
        lats = [frames.pose_errors(c, yaw, xy, yaw)[1] for c in cell_xy[(w == 1.0) & (from_prior < 1.5)]]
        assert len(lats) > 10 and np.median(np.abs(lats)) < 0.3, (k, np.median(np.abs(lats)))
        fix = make_localizer("seed+classical").localize(q)  # the product with the default boost
        assert abs(frames.pose_errors(fix.xy, fix.yaw_rad, xy, yaw)[1]) < 0.3
