"""The map product of localizer.combined: on constructed maps and on a real rendering."""

import numpy as np
import pytest

import frames
from localizer.base import Fix, OdometryOnly, Query
from localizer.combined import MapProduct
from localizer.registry import make_localizer
from tests.localizer.rendered import filter_like_queries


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
    # Its heading is the first member's; with heading="refining" the refining member's where that member's own fix
    # is the product's (the band's otherwise).
    assert MapProduct([band, _Fixed("sharp", sharp, yaw=0.1)], [1.0, 0.5]).localize(q).yaw_rad == 0.25
    refining = [band, _Fixed("sharp", sharp, yaw=0.1)]
    assert MapProduct(refining, [1.0, 0.5], heading="refining").localize(q).yaw_rad == 0.1
    assert MapProduct([band, _Fixed("far", outlier, yaw=0.1)], [1.0, 0.5], heading="refining").localize(q).yaw_rad \
        == 0.25
    # A member whose map misses the band entirely: the band's shape, its peak (0.6 m off) and all.
    lost = MapProduct([band, _Fixed("lost", outlier)], [1.0, 0.5]).localize(q)
    assert abs(lost.xy[1] - (truth[1] + 0.6)) < 0.15 and abs(lost.xy[0] - (truth[0] + 4.0)) < 0.5
    # A member without a map adds nothing.
    alone = MapProduct([band, OdometryOnly()], [1.0, 0.5]).localize(q)
    assert np.array_equal(alone.prob, band.prob)
    with pytest.raises(ValueError):
        MapProduct([band], [1.0])
    with pytest.raises(ValueError, match="heading"):
        MapProduct([band, OdometryOnly()], [1.0, 0.5], heading="last")


def test_seed_and_classical_combined_on_a_real_rendering(flat):
    loc = make_localizer("seed+classical")
    assert loc.name == "seed+classical" and [m.map_smoothing_m for m in loc.members] == [1.0, 0.5]
    for k, xy, yaw, q in filter_like_queries(flat):
        fixes = [m.localize(q) for m in loc.members]
        fix = loc.combine(q, fixes)
        lat = abs(frames.pose_errors(fix.xy, fix.yaw_rad, xy, yaw)[1])
        assert lat < 0.5, (k, lat)
        assert fix.yaw_rad == fixes[0].yaw_rad and fix.prob.shape == q.tile.shape[:2]
        assert fix.prob.sum() == pytest.approx(1.0, 1e-4) and 0.0 < fix.confidence <= 1.0
