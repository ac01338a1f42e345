"""The per-column ray caster (sim.raycast): exact ray / outline intersections, far-to-near order, and a
rendered scene of one box, one pole and one canopy in front of a level camera."""

import math

import numpy as np
import pytest

from sim import raycast

# A level camera at the origin looking east (+x), 1.5 m up, 64 x 48 px, 90 deg across.
W, H = 64, 48
CAM = (0.0, 0.0, 0.0, 1.5, W / 2.0, W / 2.0, W / 2.0 - 0.5, H / 2.0 - 0.5)
LIGHT = (np.array([0.0, 0.0, 1.0]), np.zeros(3), 1e9)  # the sun overhead, no haze


def test_a_ray_enters_and_leaves_a_circle_where_the_algebra_says():
    t1, t2, hit = raycast._circle_hit(0.0, 0.0, 1.0, 0.0, 10.0, 0.5, 1.0)
    half = math.sqrt(1.0 - 0.5 ** 2)
    assert hit and t1 == pytest.approx(10.0 - half) and t2 == pytest.approx(10.0 + half)
    assert not raycast._circle_hit(0.0, 0.0, 1.0, 0.0, 10.0, 1.5, 1.0)[2]  # passes beside it
    assert not raycast._circle_hit(0.0, 0.0, 1.0, 0.0, -10.0, 0.0, 1.0)[2]  # behind the camera


def test_a_ray_crosses_a_square_at_its_near_and_far_sides():
    square = np.array([[8.0, -1.0], [10.0, -1.0], [10.0, 1.0], [8.0, 1.0]])  # counter-clockwise
    t_in, t_out, edge, s = raycast._prism_hit(square, 0, 4, 0.0, 0.25, 1.0, 0.0)
    assert (t_in, t_out) == pytest.approx((8.0, 10.0))
    assert edge == 3 and s == pytest.approx(0.375)  # the west side (8, 1) -> (8, -1), at y = 0.25
    assert raycast._prism_hit(square, 0, 4, 0.0, 3.0, 1.0, 0.0)[2] == -1  # misses


def test_hits_are_painted_farthest_first():
    tin = np.array([3.0, 9.0, 1.0, 5.0])
    order = np.zeros(4, np.int64)
    raycast._far_to_near(tin, order, 4)
    assert list(order) == [1, 3, 0, 2]


def _scene():
    """A 2 x 2 m box 3 m high from x = 10 m, a pole 6 m ahead and 2 m left, a canopy 20 m ahead, 3 m right."""
    box = np.array([[10.0, -1.0], [12.0, -1.0], [12.0, 1.0], [10.0, 1.0]])
    prisms = (box, np.array([0]), np.array([4]), np.array([0.0]), np.array([3.0]), np.full((1, 3), 200.0),
              np.full((1, 3), 100.0), np.array([raycast.KIND_PLAIN]), np.array([7]), np.array([[0, W - 1]]))
    cylinders = (np.array([[6.0, 2.0, 0.2, 0.0, 4.0]]), np.full((1, 3), 50.0), np.array([8]), np.array([[0, W - 1]]))
    canopies = (np.array([[20.0, -3.0, 5.0, 2.0, 1.5]]), np.full((1, 3), 80.0), np.array([9]), np.array([[0, W - 1]]))
    return prisms, cylinders, canopies


def test_the_rendered_scene_has_each_solid_at_its_depth_and_the_nearer_in_front():
    img = np.zeros((H, W, 3), np.float32)
    depth = np.full((H, W), np.inf, np.float32)
    ids = np.full((H, W), -1, np.int32)
    raycast.render_columns(img, depth, ids, CAM, *_scene(), LIGHT)
    fx, cx, cy = CAM[4], CAM[6], CAM[7]
    # The box: the column straight ahead, at the camera's height, 10 m away (its west wall).
    u0 = int(round(cx))
    assert ids[int(round(cy)), u0] == 7 and depth[int(round(cy)), u0] == pytest.approx(10.0, abs=1e-4)
    # Its wall spans the rows from its top (3 m) to its foot (0 m) at 10 m.
    rows = np.flatnonzero(ids[:, u0] == 7)
    assert rows.min() == math.ceil(cy - fx * (3.0 - 1.5) / 10.0) and rows.max() == math.floor(cy + fx * 1.5 / 10.0)
    # The pole 2 m left at 6 m: its column is left of centre, drawn at about 6 m - its radius.
    u_pole = int(round(cx - fx * 2.0 / 6.0))
    assert ids[int(round(cy)), u_pole] == 8 and depth[int(round(cy)), u_pole] == pytest.approx(5.8, abs=0.05)
    # The canopy (5 m up at its centre, 20 m ahead and 3 m right) is above the horizon, right of centre.
    v, u = np.nonzero(ids == 9)
    assert len(u) and u.min() > cx and v.max() < cy
    # Nothing else was painted: the sky and ground stay where no solid is.
    assert set(np.unique(ids)) == {-1, 7, 8, 9} and np.isinf(depth[ids == -1]).all()


def test_a_solid_outside_its_column_range_is_skipped():
    prisms, cylinders, canopies = _scene()
    prisms = (*prisms[:-1], np.array([[0, 5]]))  # the box could only cover columns 0..5: not the ones it is in
    img = np.zeros((H, W, 3), np.float32)
    depth = np.full((H, W), np.inf, np.float32)
    ids = np.full((H, W), -1, np.int32)
    raycast.render_columns(img, depth, ids, CAM, prisms, cylinders, canopies, LIGHT)
    assert 7 not in ids
