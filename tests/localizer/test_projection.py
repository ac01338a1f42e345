"""Geometry projection: a flat textured world's ground image projected overhead matches the tile."""

import math

import numpy as np
import pytest
import torch

import frames
from localizer.projection import camera_matrices, overhead_grid, project_to_overhead, scale_intrinsics


def _project(cam, image, yaw, t_xy, size=256, mpp=0.2):
    feat = torch.as_tensor(image, dtype=torch.float32).permute(2, 0, 1)[None] / 255.0
    K = torch.as_tensor(cam.K.K, dtype=torch.float32)[None]
    R_cv, t_vc = camera_matrices(cam.mount)
    grid = overhead_grid(size, size, mpp)
    return project_to_overhead(
        feat, K, R_cv, t_vc, torch.tensor([yaw]), torch.tensor([t_xy], dtype=torch.float32), grid
    )


def _ncc(a, b, m):
    a, b = a[m], b[m]
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_projected_ground_image_matches_the_tile(flat_pair):
    cam, sat, xy, yaw = flat_pair
    g = cam.render(xy, yaw).image
    tile, _ = sat.tile(xy, 256, 0.2)
    proj, mask = _project(cam, g, yaw, [0.0, 0.0])
    p = proj[0].permute(1, 2, 0).numpy().mean(axis=2) * 255
    t = tile.astype(np.float32).mean(axis=2)
    # Compare where the projection is reliable: seen, and within 25 m of the camera.
    dist = np.linalg.norm(overhead_grid(256, 256, 0.2).numpy(), axis=-1)
    m = (mask[0, 0].numpy() > 0) & (dist < 25.0) & (dist > 3.0)
    assert m.sum() > 2000
    right = _ncc(p, t, m)
    assert right > 0.8
    # The same projection with the pose off by 2 m or by 5 deg matches clearly worse.
    off, _ = _project(cam, g, yaw, [2.0 * -math.sin(yaw), 2.0 * math.cos(yaw)])
    rot, _ = _project(cam, g, yaw + math.radians(5.0), [0.0, 0.0])
    for other in (off, rot):
        assert _ncc(other[0].permute(1, 2, 0).numpy().mean(axis=2) * 255, t, m) < right - 0.2


def test_projection_is_differentiable_in_the_pose(flat_pair):
    cam, _, xy, yaw = flat_pair
    g = cam.render(xy, yaw).image
    feat = torch.as_tensor(g, dtype=torch.float32).permute(2, 0, 1)[None] / 255.0
    yaw_t = torch.tensor([yaw], requires_grad=True)
    t = torch.zeros(1, 2, requires_grad=True)
    R_cv, t_vc = camera_matrices(cam.mount)
    out, _ = project_to_overhead(
        feat, torch.as_tensor(cam.K.K, dtype=torch.float32)[None], R_cv, t_vc, yaw_t, t, overhead_grid(64, 64, 0.4)
    )
    out.sum().backward()
    assert torch.isfinite(yaw_t.grad).all() and yaw_t.grad.abs().item() > 0 and t.grad.abs().sum() > 0


def test_scaled_intrinsics_keep_the_pixel_centre_convention():
    K = torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32)
    K2 = scale_intrinsics(K, 0.5)
    # A point on the principal ray lands on cx in both; pixel centre convention: (c + 0.5) * f - 0.5.
    assert float(K2[0, 2]) == pytest.approx((float(K[0, 2]) + 0.5) * 0.5 - 0.5)
    assert float(K2[0, 0]) == pytest.approx(float(K[0, 0]) * 0.5)
