"""The records that cross between the loop and the localizers (interfaces): a fix is checked before it is used."""

import math

import numpy as np

import frames
from interfaces import Fix, Pose, Query, fix_problem


def test_a_well_formed_fix_passes_and_each_malformed_one_is_named():
    ok = Fix(np.array([1.0, 2.0]), 0.5, 0.7, np.full((4, 4), 1 / 16))
    assert fix_problem(ok, (4, 4, 3)) is None and fix_problem(Fix(np.zeros(2), 0.0, 1.0), (4, 4, 3)) is None
    cases = {
        "not a Fix": (1.0, 2.0),
        "two finite metres": Fix(np.array([1.0, math.nan]), 0.0, 0.5),
        "not a number": Fix(np.zeros(2), "north", 0.5),
        "a fix heading of inf": Fix(np.zeros(2), math.inf, 0.5),
        "needs 0..1": Fix(np.zeros(2), 0.0, 1.5),
        "shape [3, 3] on a tile of [4, 4]": Fix(np.zeros(2), 0.0, 0.5, np.ones((3, 3))),
        "negative somewhere": Fix(np.zeros(2), 0.0, 0.5, -np.ones((4, 4))),
    }
    for words, fix in cases.items():
        assert words in fix_problem(fix, (4, 4, 3)), words
    assert "empty" in fix_problem(Fix(np.zeros(2), 0.0, 0.5, np.zeros((4, 4))), (4, 4, 3))


def test_a_query_s_prior_is_a_copy():
    xy = np.array([3.0, 4.0])
    q = Query(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 3), np.uint8), frames.TileGeoref((3.0, 4.0), 0.2, 8, 8),
              xy, 0.25, frames.Intrinsics.kitti_like(), frames.CameraMount())
    p = q.prior
    p.xy[0] = 99.0
    assert q.prior_xy[0] == 3.0 and p.yaw_rad == 0.25 and isinstance(Pose(xy, 0.0).copy(), Pose)
