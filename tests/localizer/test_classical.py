"""The classical matcher on real renderings."""

import math

import numpy as np
import pytest

import frames
from localizer.base import Query
from localizer.classical import ClassicalMatcher
from localizer.registry import make_localizer
from tests.localizer.rendered import filter_like_queries, on_a_lane


def test_classical_recovers_a_known_offset_on_flat_ground(flat):
    world, cam, sat = flat
    for k in (1, 3, 5):
        xy, yaw = on_a_lane(world, k)
        g = cam.render(xy, yaw, rng=np.random.default_rng(k)).image
        prior = xy + np.array([2.0, -1.5])
        tile, geo = sat.tile(prior, 512)
        q = Query(g, tile, geo, prior, yaw + math.radians(3.0), cam.K, cam.mount, 20.0, 10.0)
        fix = ClassicalMatcher().localize(q)
        lon, lat, head = frames.pose_errors(fix.xy, fix.yaw_rad, xy, yaw)
        assert abs(lat) < 0.5 and abs(head) < 1.0
        assert fix.prob is not None and fix.prob.shape == tile.shape[:2] and fix.prob.sum() == pytest.approx(1.0, 1e-4)
        assert 0.0 <= fix.confidence <= 1.0


def test_the_classical_fine_window_peaks_across_the_road_at_the_truth(flat):
    m = ClassicalMatcher()
    for k, xy, yaw, q in filter_like_queries(flat):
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
