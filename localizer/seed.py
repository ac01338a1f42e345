"""The seed model behind the localizer protocol (``seed``, ``seed-gp``, ``seed-nounc`` or a checkpoint path)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

import frames
from localizer.base import Fix, Query
from localizer.inputs import (
    ground_input,
    model_sat_px,
    tile_input,
    tile_turn,
    to_model_frame,
    to_tensor,
    to_world_frame,
)
from localizer.model import SeedModel
from localizer.projection import camera_matrices


class SeedLocalizer:
    def __init__(self, model: SeedModel, name: str = "seed", device: str | torch.device = "cpu") -> None:
        """``device``: where the model runs (its inputs are moved there, its answers back)."""
        self.device = torch.device(device)
        # channels_last: the convolutions' faster layout on CPU (same results; 181 -> 151 ms per query).
        self.model = model.eval().to(self.device, memory_format=torch.channels_last)
        self.name = name

    @property
    def map_smoothing_m(self) -> float:
        """How much a consumer of the map should smooth it (localizer.combined): 1.25 read-out cells (the
        1/2 level's, twice the model's satellite m/px: 1.0 m in the CPU configuration)."""
        return 1.25 * 2 * self.model.cfg.sat_m_per_px

    def sat_px_for(self, search_half_m: float) -> int:
        """The model's satellite input size for a search of +-``search_half_m``
        (:func:`localizer.inputs.model_sat_px`)."""
        return model_sat_px(self.model.cfg, search_half_m)

    def yaw_search_for(self, rotation_range_deg: float) -> tuple | None:
        """The checkpoint's rotation search (``SeedConfig.yaw_search``) kept within the query's stated
        heading range (+- half of it); None when off or when fewer than three candidates remain."""
        ys = self.model.cfg.yaw_search()
        if ys is None:
            return None
        kept = tuple(d for d in ys[0] if abs(d) <= 0.5 * rotation_range_deg + 1e-9)
        return (kept, ys[1]) if len(kept) >= 3 else None

    def _inputs(self, q: Query):
        """(ground [1, 3, h, w], tile [1, 3, S, S], intrinsics [1, 3, 3], the tile's turn [rad], the prior yaw in
        the model's frame [rad]): the query made into the model's inputs as training makes them
        (:mod:`localizer.inputs`)."""
        cfg = self.model.cfg
        turn = tile_turn(cfg, q.prior_yaw_rad)
        ground, K = ground_input(q.ground, q.intrinsics, cfg)
        tile, _ = tile_input(q.tile, q.tile_geo, cfg, self.sat_px_for(0.5 * q.search_range_m), turn)
        dev = self.device
        yaw0 = to_model_frame(turn, q.prior_yaw_rad, (0.0, 0.0))[0]
        return to_tensor([ground]).to(dev), to_tensor([tile]).to(dev), K[None].to(dev), turn, yaw0

    def localize(self, q: Query) -> Fix:
        """The fix for ``q``: the model's answer, ``cfg.serve_passes`` times, each pass after the first told the
        heading the one before reached as the prior's (kept within ``q``'s stated range) and so its tile turned to
        it; the position and map are the last pass's, its heading kept within that range about ``q``'s prior with
        ``cfg.heading_within_prior``."""
        half = math.radians(0.5 * q.rotation_range_deg)

        def within(yaw: float) -> float:  # the stated range about the query's own prior
            return float(frames.wrap_pi(q.prior_yaw_rad + np.clip(frames.wrap_pi(yaw - q.prior_yaw_rad), -half, half)))

        fix = self._localize_once(q)
        for _ in range(self.model.cfg.serve_passes - 1):
            fix = self._localize_once(dataclasses.replace(q, prior_yaw_rad=within(fix.yaw_rad)))
            if self.model.cfg.heading_within_prior:
                fix = dataclasses.replace(fix, yaw_rad=within(fix.yaw_rad))
        return fix

    @torch.inference_mode()
    def _localize_once(self, q: Query) -> Fix:
        ground, sat, K, turn, yaw0 = self._inputs(q)
        R_cv, t_vc = camera_matrices(q.mount, device=self.device)
        out = self.model(ground, sat, K, R_cv, t_vc, torch.tensor([yaw0], dtype=torch.float32, device=self.device),
                         search_m=0.5 * q.search_range_m, yaw_search=self.yaw_search_for(q.rotation_range_deg),
                         yaw_range_deg=0.5 * q.rotation_range_deg if self.model.cfg.heading_within_prior else None)
        out = {k: out[k].cpu() for k in ("t", "prob", "yaw")}
        yaw, t = to_world_frame(turn, float(out["yaw"][0]), out["t"][0].numpy().astype(float))
        xy = np.asarray(q.tile_geo.center_xy, float) + t
        p = out["prob"][0].numpy()
        n = p.shape[0]
        iy, ix = np.unravel_index(int(np.argmax(p)), p.shape)
        mpp = self.model.cfg.sat_m_per_px * 2
        r = max(1, int(round(2.0 / mpp)))
        conf = float(p[max(0, iy - r):iy + r + 1, max(0, ix - r):ix + r + 1].sum())
        # The search window's probabilities on the query tile's grid.
        prob = np.zeros(q.tile.shape[:2], np.float32)
        offs = (np.arange(n) - (n - 1) / 2) * mpp
        ee, nn = np.meshgrid(offs, -offs)  # the window's offsets in the model's frame
        world = np.stack([ee.ravel(), nn.ravel()], 1) @ frames.rot2(turn).T
        uv = q.tile_geo.uv_from_xy(world + np.asarray(q.tile_geo.center_xy))
        ui, vi = np.round(uv).astype(int).T
        ok = (ui >= 0) & (vi >= 0) & (ui < prob.shape[1]) & (vi < prob.shape[0])
        np.add.at(prob, (vi[ok], ui[ok]), p.ravel()[ok])
        if prob.sum() > 0:
            prob /= prob.sum()
        return Fix(xy, yaw, conf, prob)


def make_seed(name: str) -> SeedLocalizer:
    """The localizer of a seed spec (``localizer.registry.is_seed_spec``: a shipped seed name or a checkpoint path,
    with serving fields after a ``?`` or without), on ``$CVLOOP_DEVICE`` (default the CPU; the commands' ``--device``
    sets it, and worker processes inherit it). It is named as it was asked for: the shipped name or the checkpoint's
    path as given, with its serving fields (what a run's ``summary.json`` and plots label it with)."""
    from localizer.checkpoint import model_from_checkpoint, serving_args
    from localizer.model import torch_device
    from localizer.registry import seed_file

    serving = serving_args(name, name.partition("?")[2])
    return SeedLocalizer(model_from_checkpoint(seed_file(name), serving), str(name), torch_device())
