"""The model's inputs from a query's images (localizer.inputs): sizes, intrinsics, the tile's resampling and its
frame."""

import dataclasses
import math

import numpy as np
import pytest
import torch

import frames
from localizer.inputs import (
    ground_input,
    model_sat_px,
    tile_input,
    tile_turn,
    to_model_frame,
    to_tensor,
    to_world_frame,
)
from localizer.model import CPU


def test_the_tile_grows_with_the_search_and_keeps_the_trained_size_within_it():
    assert model_sat_px(CPU, CPU.search_m) == CPU.sat_px == model_sat_px(CPU, 5.0)
    grown = model_sat_px(CPU, CPU.search_m + 10.0)
    assert grown % 32 == 0 and grown >= CPU.sat_px + 2 * 10.0 / CPU.sat_m_per_px


def test_the_ground_image_and_its_intrinsics_are_scaled_together():
    K = frames.Intrinsics.kitti_like()
    img = np.zeros((K.height, K.width, 3), np.uint8)
    g, Ks = ground_input(img, K, CPU)
    assert g.shape == (*CPU.ground_hw, 3) and Ks.shape == (3, 3)
    f = CPU.ground_hw[1] / K.width
    assert float(Ks[0, 0]) == pytest.approx(K.fx * f) and float(Ks[0, 2]) == pytest.approx((K.cx + 0.5) * f - 0.5)


def test_the_model_tile_is_the_query_tile_around_the_same_centre_at_the_model_s_scale():
    # A query tile whose pixels hold their own world coordinates: the model tile's pixels must hold theirs.
    geo = frames.TileGeoref((10.0, -4.0), 0.2, 512, 512)
    u, v = np.meshgrid(np.arange(512.0), np.arange(512.0))
    xy = geo.xy_from_uv(np.stack([u.ravel(), v.ravel()], 1)).reshape(512, 512, 2)
    tile = np.zeros((512, 512, 3), np.uint8)
    tile[..., 0] = np.clip(128 + (xy[..., 0] - 10.0) * 2.0, 0, 255)
    tile[..., 1] = np.clip(128 + (xy[..., 1] + 4.0) * 2.0, 0, 255)
    out, mgeo = tile_input(tile, geo, CPU, 256)
    assert out.shape == (256, 256, 3) and mgeo.center_xy == geo.center_xy and mgeo.m_per_px == CPU.sat_m_per_px
    mu, mv = np.meshgrid(np.arange(40.0, 216.0, 8.0), np.arange(40.0, 216.0, 8.0))
    mxy = mgeo.xy_from_uv(np.stack([mu.ravel(), mv.ravel()], 1))
    want_r = 128 + (mxy[:, 0] - 10.0) * 2.0
    want_g = 128 + (mxy[:, 1] + 4.0) * 2.0
    got = out[mv.ravel().astype(int), mu.ravel().astype(int)].astype(float)
    assert np.abs(got[:, 0] - want_r).max() <= 1.0 and np.abs(got[:, 1] - want_g).max() <= 1.0


def test_images_become_a_float_batch_in_channels_last_memory():
    x = to_tensor([np.full((4, 6, 3), 255, np.uint8), np.zeros((4, 6, 3), np.uint8)])
    assert x.shape == (2, 3, 4, 6) and x.dtype == torch.float32 and float(x[0].min()) == 1.0
    assert x.is_contiguous(memory_format=torch.channels_last)


def test_a_turned_tile_puts_the_prior_heading_up_the_tile():
    """With tile_frame = "prior" a point ahead of the prior lies straight above the model tile's centre, one to its
    left straight left, and the frames' conversions invert each other."""
    cfg = dataclasses.replace(CPU, tile_frame="prior")
    prior, prior_yaw = np.array([30.0, -12.0]), math.radians(35.0)
    geo = frames.TileGeoref(tuple(prior), 0.2, 512, 512)
    u_hat = frames.rot2(prior_yaw) @ np.array([1.0, 0.0])
    for along, expect in (((20.0, 0.0), (0.0, -50.0)), ((0.0, 12.0), (-30.0, 0.0))):
        tile = np.zeros((512, 512, 3), np.uint8)
        spot = prior + frames.rot2(prior_yaw) @ np.array(along)
        u, v = np.round(geo.uv_from_xy(spot)).astype(int)
        tile[v - 2:v + 3, u - 2:u + 3] = 255
        turn = tile_turn(cfg, prior_yaw)
        out, _ = tile_input(tile, geo, cfg, cfg.sat_px, turn)
        vv, uu = np.unravel_index(int(np.argmax(out[..., 0])), out.shape[:2])
        c = (cfg.sat_px - 1) / 2.0
        assert abs(uu - c - expect[0]) <= 1.0 and abs(vv - c - expect[1]) <= 1.0
    assert abs(float(frames.wrap_pi(tile_turn(cfg, prior_yaw) + math.pi / 2 - prior_yaw))) < 1e-9
    yaw_m, t_m = to_model_frame(turn, prior_yaw, 20.0 * u_hat)
    assert yaw_m == pytest.approx(math.pi / 2) and np.allclose(t_m, [0.0, 20.0])
    yaw_w, t_w = to_world_frame(turn, yaw_m, t_m)
    assert yaw_w == pytest.approx(prior_yaw) and np.allclose(t_w, 20.0 * u_hat)
