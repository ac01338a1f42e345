"""Convention pins (with their misreadings) and geometry against closed forms and round trips."""

import math

import numpy as np
import pytest

import frames


def test_yaw_plus_90_points_north():
    assert np.allclose(frames.heading_vector(math.pi / 2), [0.0, 1.0])
    # SUMO: 0 deg = north, 90 deg = east (clockwise); yaw = radians(90 - alpha).
    assert frames.yaw_from_sumo_angle(0.0) == pytest.approx(math.pi / 2)
    assert frames.yaw_from_sumo_angle(90.0) == pytest.approx(0.0)
    # The misreading "SUMO angle is CCW from east" would give pi/2 for alpha = 90: it must not.
    assert frames.yaw_from_sumo_angle(90.0) != pytest.approx(math.pi / 2)


def test_sumo_angle_round_trip():
    a = np.array([0.0, 45.0, 90.0, 179.0, 270.0, 359.0])
    assert np.allclose(frames.sumo_angle_from_yaw(frames.yaw_from_sumo_angle(a)), a)


def test_tile_plus_v_is_south_and_plus_u_east():
    geo = frames.TileGeoref((100.0, 200.0), 0.2, 101, 101)
    c = np.array([50.0, 50.0])
    assert np.allclose(geo.uv_from_xy([100.0, 200.0]), c)
    south = geo.uv_from_xy([100.0, 190.0])
    assert south[1] == pytest.approx(100.0) and south[0] == pytest.approx(50.0)
    east = geo.uv_from_xy([110.0, 200.0])
    assert east[0] == pytest.approx(100.0) and east[1] == pytest.approx(50.0)
    # Misreading "v north" would put a point 10 m south above the centre.
    assert not south[1] < c[1]


def test_rotated_tile_round_trip():
    geo = frames.TileGeoref((5.0, -3.0), 0.25, 64, 48, rotation_rad=0.7)
    xy = np.random.default_rng(0).uniform(-10, 10, (20, 2))
    assert np.allclose(geo.xy_from_uv(geo.uv_from_xy(xy)), xy)
    # +u points along the rotation direction.
    d = geo.uv_from_xy(np.array([5.0, -3.0]) + [math.cos(0.7), math.sin(0.7)]) - geo.uv_from_xy([5.0, -3.0])
    assert np.allclose(d, [4.0, 0.0])


def test_sideways_offset_is_lateral():
    # Truth heading north; the estimate 2 m to the west = to the vehicle's left.
    lon, lat, head = frames.pose_errors([-2.0, 0.0], math.pi / 2, [0.0, 0.0], math.pi / 2)
    assert lat == pytest.approx(2.0) and lon == pytest.approx(0.0, abs=1e-12) and head == pytest.approx(0.0)
    # The swapped reading (world x as longitudinal) would call it longitudinal: it must not.
    assert abs(lon) < 1e-9 and abs(lat) > 1.0
    lon, lat, _ = frames.pose_errors([0.0, 3.0], math.pi / 2, [0.0, 0.0], math.pi / 2)
    assert lon == pytest.approx(3.0) and lat == pytest.approx(0.0, abs=1e-12)


def test_heading_error_wraps_into_half_open_interval():
    _, _, h = frames.pose_errors([0, 0], math.radians(179.0), [0, 0], math.radians(-179.0))
    assert h == pytest.approx(-2.0)
    assert frames.wrap_deg(180.0) == pytest.approx(180.0)
    assert frames.wrap_deg(-180.0) == pytest.approx(180.0)


def test_front_bumper_centre_round_trip():
    c = frames.centre_from_front_bumper([10.0, 0.0], 0.0, 4.0)
    assert np.allclose(c, [8.0, 0.0])
    assert np.allclose(frames.front_bumper_from_centre(c, 0.0, 4.0), [10.0, 0.0])


def test_highway_env_mirror():
    assert np.allclose(frames.xy_world_from_highway_env([3.0, 4.0]), [3.0, -4.0])
    assert frames.yaw_from_highway_env(0.3) == pytest.approx(-0.3)


def test_camera_axes_closed_form():
    K = frames.Intrinsics.kitti_like()
    mount = frames.CameraMount()
    # Vehicle at origin facing north: a point 10 m north at camera height lies on the principal point;
    # a point 10 m north, 1 m east lies right of it (u > cx) by fx / 10.
    pts = np.array([[0.0, 10.0, 1.65], [1.0, 10.0, 1.65], [0.0, 10.0, 0.65]])
    uv, z = frames.project_points(pts, [0.0, 0.0], math.pi / 2, K.K, mount)
    assert np.allclose(z, 10.0)
    assert np.allclose(uv[0], [K.cx, K.cy])
    assert uv[1, 0] - K.cx == pytest.approx(K.fx / 10.0)
    assert uv[2, 1] - K.cy == pytest.approx(K.fy / 10.0)  # lower point -> larger v (down)


def test_ground_homography_matches_projection_with_tilt():
    K = frames.Intrinsics.kitti_like()
    mount = frames.CameraMount(forward_m=0.5, left_m=-0.2, pitch_rad=0.02, roll_rad=-0.015)
    xy, yaw = np.array([3.0, -4.0]), 0.4
    g = np.random.default_rng(1).uniform([5, -5], [30, 5], (50, 2))
    g_world = xy + g @ frames.rot2(yaw).T
    uv, _ = frames.project_points(np.column_stack([g_world, np.zeros(50)]), xy, yaw, K.K, mount)
    H = frames.H_pixel_from_ground(xy, yaw, K.K, mount)
    p = np.column_stack([g_world, np.ones(50)]) @ H.T
    assert np.allclose(p[:, :2] / p[:, 2:], uv, atol=1e-9)


def test_tilt_homography_is_pure_rotation():
    K = frames.Intrinsics.kitti_like()
    level = frames.CameraMount()
    tilted = frames.CameraMount(pitch_rad=0.03, roll_rad=0.02)
    pts = np.random.default_rng(2).uniform([-20, 10, 0], [20, 60, 10], (30, 3))
    uv_l, _ = frames.project_points(pts, [0, 0], math.pi / 2, K.K, level)
    uv_t, _ = frames.project_points(pts, [0, 0], math.pi / 2, K.K, tilted)
    H = frames.H_tilted_from_level(K.K, tilted)
    p = np.column_stack([uv_l, np.ones(30)]) @ H.T
    assert np.allclose(p[:, :2] / p[:, 2:], uv_t, atol=1e-8)
    # Pitch up moves the scene down in the image.
    up = frames.CameraMount(pitch_rad=0.05)
    uv_u, _ = frames.project_points(pts, [0, 0], math.pi / 2, K.K, up)
    assert np.all(uv_u[:, 1] > uv_l[:, 1])
