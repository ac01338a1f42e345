"""Geometry projection (GP, the paper's Eq. 1) in torch: ground-view features onto the overhead grid.

Every cell of a north-up overhead grid (the satellite tile's, at some feature level) is taken as a
ground-plane point; it is projected into the ground camera at the vehicle pose (yaw, t) and the
ground feature map is sampled there. Cells behind the camera or outside its image are masked.
Differentiable in the pose, so that optimisers (the seed model's, the LM baseline) can use it.

Conventions are those of :mod:`frames` (world x east, y north; camera x right, y down, z forward;
pixel (0, 0) is the centre of the top-left pixel, which is ``grid_sample``'s ``align_corners=True``).
The pose's ``t`` is the vehicle position [m] relative to the grid centre, in world axes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

import frames


def overhead_grid(height: int, width: int, m_per_px: float, device=None, dtype=torch.float32) -> torch.Tensor:
    """World offsets (east, north) [m] of the cells of a north-up grid from its centre: [H, W, 2]."""
    v = torch.arange(height, device=device, dtype=dtype) - (height - 1) / 2.0
    u = torch.arange(width, device=device, dtype=dtype) - (width - 1) / 2.0
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu * m_per_px, -vv * m_per_px], dim=-1)


def camera_matrices(mount: frames.CameraMount, device=None, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """(R_cam_from_vehicle [3, 3], camera position in the vehicle frame [3])."""
    import numpy as np

    R_vc = frames.R_VEHICLE_FROM_LEVELCAM @ frames.R_levelcam_from_cam(mount.pitch_rad, mount.roll_rad)
    t_vc = np.array([mount.forward_m, mount.left_m, mount.height_m])
    return (torch.as_tensor(R_vc.T, device=device, dtype=dtype), torch.as_tensor(t_vc, device=device, dtype=dtype))


def project_cells(K: torch.Tensor, R_cv: torch.Tensor, t_vc: torch.Tensor, yaw: torch.Tensor, t: torch.Tensor,
                  grid_xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pixel (u, v) and depth z [B, H, W] of the overhead cells' ground points in the camera (Eq. 1)."""
    c, s = torch.cos(yaw)[:, None, None], torch.sin(yaw)[:, None, None]
    d = grid_xy[None] - t[:, None, None, :]  # [B, H, W, 2] world offset from the vehicle
    fwd = c * d[..., 0] + s * d[..., 1]
    left = -s * d[..., 0] + c * d[..., 1]
    rel = torch.stack([fwd, left, torch.zeros_like(fwd)], dim=-1) - t_vc  # point minus camera, vehicle frame
    cam = rel @ R_cv.T  # [B, H, W, 3]
    z = cam[..., 2]
    zc = z.clamp(min=1e-3)
    u = K[:, 0, 0, None, None] * cam[..., 0] / zc + K[:, 0, 2, None, None]
    v = K[:, 1, 1, None, None] * cam[..., 1] / zc + K[:, 1, 2, None, None]
    return u, v, z


def project_to_overhead(feat: torch.Tensor, K: torch.Tensor, R_cv: torch.Tensor, t_vc: torch.Tensor,
                        yaw: torch.Tensor, t: torch.Tensor, grid_xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ground features at the projections of the overhead cells.

    Args:
        feat: [B, C, Hg, Wg] ground-view features; ``K`` [B, 3, 3] their intrinsics (scaled to the
            feature map's pixels); ``R_cv`` [3, 3] / ``t_vc`` [3] from :func:`camera_matrices`.
        yaw: [B] vehicle yaw [rad]; ``t``: [B, 2] vehicle position relative to the grid centre [m].
        grid_xy: [H, W, 2] cell offsets from :func:`overhead_grid`.
    Returns:
        (features [B, C, H, W], mask [B, 1, H, W] with 1 where the cell is seen by the camera).
    """
    return sample_cells(feat, *project_cells(K, R_cv, t_vc, yaw, t, grid_xy))


def sample_cells(
    feat: torch.Tensor, u: torch.Tensor, v: torch.Tensor, z: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``feat`` at the cells' projections (u, v, z from :func:`project_cells`): (features, mask)."""
    B, _, Hg, Wg = feat.shape
    inside = (z > 0.1) & (u >= 0) & (u <= Wg - 1) & (v >= 0) & (v <= Hg - 1)
    norm = torch.stack([2.0 * u / (Wg - 1) - 1.0, 2.0 * v / (Hg - 1) - 1.0], dim=-1)
    out = F.grid_sample(feat, norm, mode="bilinear", padding_mode="zeros", align_corners=True)
    mask = inside[:, None].to(feat.dtype)
    return out * mask, mask


def scale_intrinsics(K: torch.Tensor, factor: float) -> torch.Tensor:
    """Intrinsics of a feature map ``factor`` times the image's size (pixel-centre convention)."""
    S = torch.tensor(
        [[factor, 0.0, 0.5 * factor - 0.5], [0.0, factor, 0.5 * factor - 0.5], [0.0, 0.0, 1.0]],
        dtype=K.dtype,
        device=K.device,
    )
    return S @ K
