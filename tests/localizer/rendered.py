"""Poses and queries on the flat small world (see conftest.flat) that several localizer tests share."""

import math

import numpy as np

from localizer.base import Query


def on_a_lane(world, k=3):
    lane = list(world.network.edges.values())[k].lanes[0]
    p0, p1 = lane.shape[0], lane.shape[-1]
    return p0 + 0.5 * (p1 - p0), math.atan2(*(p1 - p0)[::-1])


def filter_like_queries(flat):
    """(k, truth xy, truth yaw, query) on two lanes: the prior 1 m off and 0.3 deg off, told +-1 deg."""
    world, cam, sat = flat
    for k in (1, 3):
        xy, yaw = on_a_lane(world, k)
        g = cam.render(xy, yaw, rng=np.random.default_rng(k)).image
        prior = xy + np.array([0.8, -0.6])
        tile, geo = sat.tile(prior, 512)
        yield k, xy, yaw, Query(g, tile, geo, prior, yaw + math.radians(0.3), cam.K, cam.mount, 40.0, 2.0)
