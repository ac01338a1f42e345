"""The ground camera and the satellite against the camera model of frames (closed forms)."""

import dataclasses
import math

import numpy as np
import pytest

import frames
from sim import geometry2d as g2
from sim.materials import Mat
from sim.sensors import GroundCamera, GroundConditions, SatelliteCamera, SatelliteCapture, TrafficBoxes
from sim.world import SolidKind, SolidsBuilder

QUIET = GroundConditions(noise_sigma=0.0, tilt_sigma_deg=0.0)
CLEAN_SAT = SatelliteCapture(blur_sigma_px=0.0, noise_sigma=0.0, jpeg_quality=100, exposure=1.0,
                             colour_gain=(1.0, 1.0, 1.0), sun_elevation_deg=90.0)


def _world_with(world, sb: SolidsBuilder, mats=None):
    return dataclasses.replace(world, solids=sb.build(), mats=world.mats if mats is None else mats,
                               sat_cars=np.zeros((0, 5)), sat_car_colour=np.zeros((0, 3), np.float32))


def _centre(world):
    return np.array(world.raster.center_xy)


def _pole_world(small_world, xy, yaw, fwd_left):
    pole = xy + frames.rot2(yaw) @ np.array(fwd_left)
    sb = SolidsBuilder()
    sb.cyl.append((pole[0], pole[1], 0.15, 0.0, 3.0))
    sb.cyl_col.append(np.array((250, 0, 0), np.float32))
    return pole, _world_with(small_world, sb)


def test_marker_columns_are_exactly_those_whose_rays_hit_it(small_world):
    xy, yaw = _centre(small_world), 0.3
    pole, world = _pole_world(small_world, xy, yaw, [15.0, 2.0])
    cam = GroundCamera(world, conditions=QUIET)
    f = cam.render(xy, yaw, with_depth=True)
    # Closed form: column u's ray (forward + a * left, a = -(u - cx) / fx) passes within r of the pole.
    p = frames.rot2(-yaw) @ (pole - xy)  # pole in the vehicle frame
    u = np.arange(cam.K.width)
    a = -(u - cam.K.cx) / cam.K.fx
    dist = np.abs(p[1] - a * p[0]) / np.sqrt(1 + a * a)
    (_, v), = frames.project_points(np.array([[pole[0], pole[1], 1.0]]), xy, yaw, cam.K.K, cam.mount)[0]
    drawn = np.nonzero(f.ids[int(round(v))] == 1_000_000)[0]
    assert drawn.tolist() == np.nonzero(dist < 0.15)[0].tolist()
    # Its top: the rows whose pixel centres lie above the projected top are not the pole.
    (u_top, v_top), = frames.project_points(np.array([[pole[0], pole[1], 3.0]]), xy, yaw, cam.K.K, cam.mount)[0]
    col = f.ids[:, int(round(u_top))] == 1_000_000
    assert np.nonzero(col)[0].min() == int(np.ceil(v_top - 0.05))  # front surface slightly nearer than the axis


def test_marker_is_drawn_where_the_tilted_camera_projects_it(small_world):
    xy, yaw = _centre(small_world), 0.3
    pole, world = _pole_world(small_world, xy, yaw, [15.0, 2.0])
    mount = frames.CameraMount(pitch_rad=0.01, roll_rad=0.008)
    cam = GroundCamera(world, conditions=QUIET)
    f = cam.render(xy, yaw, mount=mount, with_depth=True)
    for z in (0.5, 1.5, 2.5):
        (u, v), = frames.project_points(np.array([[pole[0], pole[1], z]]), xy, yaw, cam.K.K, mount)[0]
        cols = np.nonzero(f.ids[int(round(v))] == 1_000_000)[0]
        assert len(cols) >= 4
        assert abs(cols.mean() - u) < 0.6  # a centroid of whole pixels: up to half a pixel of quantisation


def test_ground_plane_homography_agrees_with_the_renderer(small_world):
    xy, yaw = _centre(small_world), -0.8
    # The disc is centred on a raster pixel centre, so that its drawn pixels are symmetric about it.
    uv = np.round(small_world.raster.uv_from_xy(xy + frames.rot2(yaw) @ np.array([14.0, 1.0])))
    spot = small_world.raster.xy_from_uv(uv)
    mats = small_world.mats.copy()
    r = int(6.0 / small_world.raster.m_per_px)
    mats[int(uv[1]) - r:int(uv[1]) + r, int(uv[0]) - r:int(uv[0]) + r] = Mat.KERB
    import cv2

    cv2.circle(mats, tuple(np.round(uv * 16).astype(int)), int(0.5 / small_world.raster.m_per_px * 16), int(Mat.CRACK),
               -1, cv2.LINE_8, 4)
    world = _world_with(small_world, SolidsBuilder(), mats)
    cam = GroundCamera(world, conditions=QUIET)
    mount = frames.CameraMount(pitch_rad=-0.012, roll_rad=0.01)
    img = cam.render(xy, yaw, mount=mount).image.astype(float).mean(axis=2)
    H = frames.H_pixel_from_ground(xy, yaw, cam.K.K, mount)
    p = H @ np.array([spot[0], spot[1], 1.0])
    pu, pv = p[:2] / p[2]
    u0, v0 = int(round(pu)), int(round(pv))
    win = img[v0 - 8:v0 + 9, u0 - 20:u0 + 21]
    dark = np.clip(np.median(win) - win, 0, None)
    dark[dark < 0.2 * dark.max()] = 0
    vv, uu = np.mgrid[v0 - 8:v0 + 9, u0 - 20:u0 + 21]
    cu, cv = (dark * uu).sum() / dark.sum(), (dark * vv).sum() / dark.sum()
    assert math.hypot(cu - pu, cv - pv) < 0.5


def test_near_building_hides_far_one(small_world):
    xy, yaw = _centre(small_world), 1.0
    fwd = frames.heading_vector(yaw)
    sb = SolidsBuilder()
    sb.prism(g2.oriented_rect(xy + 8 * fwd, fwd, 3.0, 3.0), 0.0, 2.5, (200, 0, 0), SolidKind.PLAIN)
    sb.prism(g2.oriented_rect(xy + 25 * fwd, fwd, 10.0, 10.0), 0.0, 20.0, (0, 0, 200), SolidKind.PLAIN)
    cam = GroundCamera(_world_with(small_world, sb), conditions=QUIET)
    f = cam.render(xy, yaw, with_depth=True)
    u, v = int(round(cam.K.cx)), int(round(cam.K.cy))
    assert f.ids[v, u] == 0  # the near box, prism 0
    assert f.ids[v - 45, u] == 1  # above the near box's top (2.5 m at 6.5 m depth), the far one shows
    sb2 = SolidsBuilder()
    sb2.prism(g2.oriented_rect(xy + 25 * fwd, fwd, 10.0, 10.0), 0.0, 20.0, (0, 0, 200), SolidKind.PLAIN)
    f2 = GroundCamera(_world_with(small_world, sb2), conditions=QUIET).render(xy, yaw, with_depth=True)
    assert f2.ids[v, u] == 0  # now the far box (index 0 in that world) is visible there
    assert f2.depth[v, u] == pytest.approx(20.0, abs=0.05)  # its front wall: 25 m - 5 m


def test_traffic_is_drawn_in_the_ground_view_only(small_world):
    xy, yaw = _centre(small_world), 0.0
    car = xy + np.array([10.0, 0.0])
    traffic = TrafficBoxes(np.array([[car[0], car[1], 0.0, 4.5, 1.8]]), np.array([[0, 200, 0]], np.float32))
    cam = GroundCamera(small_world, conditions=QUIET)
    f = cam.render(xy, yaw, traffic=traffic, with_depth=True)
    assert (f.ids == 3_000_000).sum() > 100
    assert f.depth[f.ids == 3_000_000].min() == pytest.approx(10.0 - 2.25, abs=0.05)


def test_building_corner_lands_in_the_tile_where_the_world_puts_it(small_world):
    c = _centre(small_world) + np.array([0.37, -0.21])
    rect = np.array([c, c + [20.0, 0.0], c + [20.0, 12.0], c + [0.0, 12.0]])
    sb = SolidsBuilder()
    sb.prism(rect, 0.0, 15.0, (200, 200, 200), SolidKind.PLAIN, roof=(250, 250, 250))
    mats = np.full_like(small_world.mats, int(Mat.PATCH))
    sat = SatelliteCamera(_world_with(small_world, sb, mats), CLEAN_SAT)
    tile, geo = sat.tile(c + [3.0, 3.0], 128)
    img = tile.astype(float).mean(axis=2)
    lo, hi = np.median(img[:, :20]), 250.0 * 1.0
    # Scan east along the row 4 m north of the south-west corner: the roof starts at the corner's u.
    u_c, v_c = geo.uv_from_xy(rect[0])
    row = img[int(round(geo.uv_from_xy(rect[0] + [0, 4.0])[1]))]
    k = np.nonzero(row > (lo + hi) / 2)[0][0]
    u_cross = k - 1 + ((lo + hi) / 2 - row[k - 1]) / (row[k] - row[k - 1])
    assert abs(u_cross - u_c) < 0.5
    # Scan north (up the image) along the column 4 m east of the corner: the roof starts at v_c.
    col = img[:, int(round(geo.uv_from_xy(rect[0] + [4.0, 0])[0]))]
    k = np.nonzero(col[::-1] > (lo + hi) / 2)[0][0]  # from the bottom (south) upwards
    kk = len(col) - 1 - k
    v_cross = kk + 1 - ((lo + hi) / 2 - col[kk + 1]) / (col[kk] - col[kk + 1])
    assert abs(v_cross - v_c) < 0.5


def test_rotated_tile_puts_the_building_where_its_georeference_says(small_world):
    c = _centre(small_world)
    rect = np.array([c, c + [20.0, 0.0], c + [20.0, 12.0], c + [0.0, 12.0]])
    sb = SolidsBuilder()
    sb.prism(rect, 0.0, 15.0, (200, 200, 200), SolidKind.PLAIN, roof=(250, 250, 250))
    mats = np.full_like(small_world.mats, int(Mat.PATCH))
    sat = SatelliteCamera(_world_with(small_world, sb, mats), CLEAN_SAT)
    tile, geo = sat.tile(c, 160, rotation_rad=0.6)
    img = tile.astype(float).mean(axis=2)
    inside = geo.uv_from_xy(rect.mean(axis=0))
    outside = geo.uv_from_xy(c + [-3.0, -3.0])
    assert img[int(round(inside[1])), int(round(inside[0]))] > 200
    assert img[int(round(outside[1])), int(round(outside[0]))] < 120


def test_satellite_does_not_see_ground_time_parked_cars(small_world):
    sb = SolidsBuilder()
    c = _centre(small_world)
    sb.car(c, 0.0, 4.5, 1.8, (255, 0, 0))
    mats = np.full_like(small_world.mats, int(Mat.PATCH))
    sat = SatelliteCamera(_world_with(small_world, sb, mats), CLEAN_SAT)
    tile, _ = sat.tile(c, 64)
    assert tile[..., 0].max() < 120  # no red car in the satellite's time
    cam = GroundCamera(_world_with(small_world, sb, mats), conditions=QUIET)
    f = cam.render(c - [10.0, 0.0], 0.0, with_depth=True)
    assert (f.ids == 0).sum() > 50  # but the ground camera sees it


def test_canopy_hides_the_road_from_the_satellite(small_world):
    c = _centre(small_world)
    sb = SolidsBuilder()
    sb.ell.append((c[0], c[1], 6.0, 3.0, 2.5))
    sb.ell_tint.append(np.ones(3, np.float32))
    mats = np.full_like(small_world.mats, int(Mat.WHITE))
    sat = SatelliteCamera(_world_with(small_world, sb, mats), CLEAN_SAT)
    tile, geo = sat.tile(c, 64)
    u, v = geo.uv_from_xy(c)
    assert tile[int(v), int(u)].mean() < 150  # canopy, not the white road paint under it
    assert tile[2, 2].mean() > 200


def test_rendering_is_deterministic_and_seed_dependent():
    from sim.world import build_world

    a = build_world("grid:seed=7,blocks=1,block_m=80")
    b = build_world("grid:seed=7,blocks=1,block_m=80")
    c = build_world("grid:seed=8,blocks=1,block_m=80")
    assert np.array_equal(a.mats, b.mats)
    xy = np.array(a.raster.center_xy)

    def images(w):
        cam, sat = GroundCamera(w), SatelliteCamera(w)
        g = cam.render(xy, 0.4, rng=np.random.default_rng(3)).image
        return g, sat.tile(xy, 256)[0]

    ga, ta = images(a)
    gb, tb = images(b)
    gc, tc = images(c)
    assert ga.tobytes() == gb.tobytes() and ta.tobytes() == tb.tobytes()
    assert ga.tobytes() != gc.tobytes() and ta.tobytes() != tc.tobytes()


def test_the_ground_texture_is_sampled_on_a_window_pixel_for_pixel_as_on_the_whole_texture():
    """``remap_window`` (the ground camera's texture lookup; OpenCV's remap overflows its 32-bit offsets on a
    texture of over 2 GiB) gives exactly ``cv2.remap`` on the whole source: maps turned, scaled and shifted across
    the source's edges and wholly outside it, and maps with NaN."""
    import cv2

    from sim.sensors import remap_window

    rng = np.random.default_rng(0)
    src = rng.integers(0, 255, (300, 400, 3), dtype=np.uint8)
    f, left = np.meshgrid(np.arange(64, dtype=np.float32), np.arange(32, dtype=np.float32))
    for trial in range(120):
        cu, cv = rng.uniform(-60, 460), rng.uniform(-60, 360)
        a, k = rng.uniform(0, 2 * math.pi), rng.uniform(0.2, 3.0)
        mu = (cu + k * (math.cos(a) * f - math.sin(a) * left)).astype(np.float32)
        mv = (cv + k * (math.sin(a) * f + math.cos(a) * left)).astype(np.float32)
        if trial % 10 == 0:
            mu[3, 5] = np.nan
        full = cv2.remap(src, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(110, 100, 80))
        assert np.array_equal(remap_window(src, mu, mv, (110, 100, 80)), full)
    far = np.full((8, 8), -500.0, np.float32)
    assert (remap_window(src, far, far, (110, 100, 80)) == (110, 100, 80)).all()
