"""The seed model's inputs made from a query's images: one path for serving (:mod:`localizer.seed`) and for
training (:mod:`localizer.data`), so that the same pose gives the model the same input in both.

A query carries the ground image at the camera's resolution and a satellite tile at the protocol's 0.2 m/px
(:func:`localizer.query_splits.query_tile_px`); the model takes the ground image at ``SeedConfig.ground_hw``
(area-averaged) with its intrinsics scaled to it, and a tile of its own size and scale around the query tile's
centre (affine resampling of the query's tile).

The model's frame (``SeedConfig.tile_frame``): with ``"world"`` the model tile is north-up and the model takes
and gives world yaws and east / north offsets; with ``"prior"`` the tile is turned so that the prior's heading
points up it (as the public code's loader rotates the satellite image to the vehicle's heading), so the model
sees every query in the same orientation and only a residual rotation is left to find. :func:`tile_turn` is
that turn; :func:`to_model_frame` and :func:`to_world_frame` carry a pose across it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

import frames
from localizer.model import SeedConfig
from localizer.projection import scale_intrinsics


def model_sat_px(cfg: SeedConfig, search_half_m: float) -> int:
    """The model's satellite input size [px] for a search of +-``search_half_m`` [m]: the trained size, grown
    (fully convolutional, same m/px) so that the correlation template keeps its trained size."""
    extra = max(0.0, search_half_m - cfg.search_m)
    return cfg.sat_px + 32 * int(math.ceil(2 * extra / cfg.sat_m_per_px / 32))


def ground_input(image: np.ndarray, intrinsics: frames.Intrinsics, cfg: SeedConfig) -> tuple[np.ndarray, torch.Tensor]:
    """(the ground image at the model's input size, uint8 [h, w, 3], area-averaged; its intrinsics [3, 3])."""
    h, w = cfg.ground_hw
    ground = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    return ground, scale_intrinsics(torch.as_tensor(intrinsics.K, dtype=torch.float32), w / intrinsics.width)


def tile_turn(cfg: SeedConfig, prior_yaw_rad: float) -> float:
    """The world direction [rad] of the model tile's +u axis for a prior heading ``prior_yaw_rad``: 0 (north-up)
    when ``cfg.tile_frame`` is ``"world"``, ``prior_yaw_rad - pi/2`` (the prior's heading up the tile, +u to its
    right) when it is ``"prior"``."""
    return float(frames.wrap_pi(prior_yaw_rad - 0.5 * math.pi)) if cfg.tile_frame == "prior" else 0.0


def to_model_frame(turn_rad: float, yaw_rad: float, t_xy) -> tuple[float, np.ndarray]:
    """A world yaw [rad] and an offset (east, north) [m] in the model's frame of a tile turned by ``turn_rad``."""
    return float(yaw_rad - turn_rad), frames.rot2(-turn_rad) @ np.asarray(t_xy, float)


def to_world_frame(turn_rad: float, yaw_rad: float, t_xy) -> tuple[float, np.ndarray]:
    """The inverse of :func:`to_model_frame`: a model-frame yaw and offset back in the world."""
    return float(frames.wrap_pi(yaw_rad + turn_rad)), frames.rot2(turn_rad) @ np.asarray(t_xy, float)


def tile_input(tile: np.ndarray, geo: frames.TileGeoref, cfg: SeedConfig, size_px: int, turn_rad: float = 0.0
               ) -> tuple[np.ndarray, frames.TileGeoref]:
    """(the model's tile: ``size_px`` square at ``cfg.sat_m_per_px`` around the query tile's centre, its +u axis
    along the world direction ``turn_rad`` (:func:`tile_turn`), uint8 [S, S, 3], resampled from the query's
    ``tile`` with georeference ``geo`` (black where a turned tile reaches beyond it); the model tile's
    georeference)."""
    model_geo = frames.TileGeoref(geo.center_xy, cfg.sat_m_per_px, size_px, size_px, turn_rad)
    A_m = np.vstack([model_geo.A_uv_from_xy, [0, 0, 1]])
    A_q = np.vstack([geo.A_uv_from_xy, [0, 0, 1]])
    M = (A_m @ np.linalg.inv(A_q))[:2]
    shrink = float(np.hypot(M[0, 0], M[0, 1])) < 1
    out = cv2.warpAffine(tile, M, (size_px, size_px), flags=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return out, model_geo


def to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    """uint8 images [H, W, 3] -> float [N, 3, H, W] in 0..1, in channels-last memory (the convolutions' faster
    layout on CPU; the permuted stack already is, so this copies nothing more)."""
    x = torch.as_tensor(np.stack(images), dtype=torch.float32).permute(0, 3, 1, 2) / 255.0
    return x.contiguous(memory_format=torch.channels_last)
