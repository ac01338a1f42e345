"""The ``lm`` baseline's optimizer: Levenberg–Marquardt over (yaw, tx, ty) on projected features.

Its backbones are swapped for fixed high-pass colour pyramids so that the test measures the
optimizer and the geometry, not the training: on a flat world seen by both sensors at one time, LM
must recover a lateral prior offset. (Heading is not asserted: with raw colour features a heading
error trades against a lateral shift, the ambiguity that learned features and the seed method's
pose optimizer exist to break.)
"""

import math

import numpy as np
import torch.nn.functional as F
from torch import nn

import frames
from localizer.base import Query
from localizer.lm import LMLocalizer
from localizer.model import CPU, SeedModel


class Pyramid(nn.Module):
    """Features at strides 8, 4, 2: the image minus its local mean, L2-normalised per pixel."""

    def __init__(self, sat: bool = False) -> None:
        super().__init__()
        self.sat = sat

    def forward(self, x):
        out = []
        for s in (8, 4, 2):
            f = F.avg_pool2d(x, s)
            f = f - F.avg_pool2d(f, 5, stride=1, padding=2, count_include_pad=False)
            out.append(F.normalize(f, dim=1))
        return (out, None) if self.sat else out


def _lm():
    m = SeedModel(CPU)
    m.ground_net, m.sat_net = Pyramid(), Pyramid(sat=True)
    return LMLocalizer(m)


def test_lm_recovers_a_lateral_prior_offset_on_a_flat_world(flat_pair):
    cam, sat, xy, yaw = flat_pair
    ground = cam.render(xy, yaw).image
    lm = _lm()
    for d_lat, d_lon, d_yaw in ((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0)):
        prior = xy + frames.rot2(yaw) @ np.array([d_lon, d_lat])
        prior_yaw = yaw + math.radians(d_yaw)
        tile, geo = sat.tile(prior, 512, 0.2)
        q = Query(ground, tile, geo, prior, prior_yaw, cam.K, cam.mount, 20.0, 20.0)
        fix = lm.localize(q)
        before = frames.pose_errors(prior, prior_yaw, xy, yaw)
        after = frames.pose_errors(fix.xy, fix.yaw_rad, xy, yaw)
        assert abs(after[1]) < 0.3 * abs(before[1])  # lateral mostly recovered
        assert abs(after[0]) < 1.0 and abs(after[2]) < 0.5  # without running away along the road or in heading
        assert 0.0 <= fix.confidence <= 1.0


def test_lm_stays_inside_the_prior_box(flat_pair):
    cam, sat, xy, yaw = flat_pair
    ground = np.full_like(cam.render(xy, yaw).image, 128)  # nothing to match: the fit must not run away
    tile, geo = sat.tile(xy, 512, 0.2)
    fix = _lm().localize(Query(ground, tile, geo, xy, yaw, cam.K, cam.mount, 4.0, 10.0))
    assert np.all(np.abs(fix.xy - xy) <= 2.0 + 1e-6)
    assert abs(frames.wrap_pi(fix.yaw_rad - yaw)) <= math.radians(5.0) + 1e-6
