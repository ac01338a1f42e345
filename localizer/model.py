"""The seed model assembled: backbones, GP + cross-view transformer, pose optimizer, correlation.

Poses are relative to the prior: the satellite tile is centred on the prior position, and the model
estimates the vehicle's yaw (absolute, world frame) and its position ``t`` [m] (east, north) from the
tile centre. Coarse to fine over the levels 1/8, 1/4, 1/2 for ``iterations`` rounds, the optimizer
updates (yaw, t); only its final yaw is kept (its translations are supervised and discarded). The
translation is read out by the uncertainty-guided correlation of the finest level's synthesised
features at (final yaw, t = 0) against the satellite features. Training may also correlate the
coarser levels (``aux_levels``) to give their features a matching signal of their own.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from localizer.attention import GeometryGuidedCrossAttention
from localizer.backbone import VGGUNet
from localizer.correlation import masked_ncc, probability, subpixel_argmax, uncertainty_guided
from localizer.pose_optimizer import NeuralPoseOptimizer
from localizer.projection import overhead_grid, project_cells, sample_cells, scale_intrinsics

LEVELS = (8, 4, 2)  # feature strides, coarse to fine


@dataclass(frozen=True)
class SeedConfig:
    """Model configuration. ``paper``: the paper's sizes (a GPU); ``cpu``: what trains on 2 cores."""

    name: str = "cpu"
    ground_hw: tuple[int, int] = (64, 256)  # ground image fed to the model [px]
    sat_px: int = 256  # satellite tile fed to the model [px]
    sat_m_per_px: float = 0.4
    width: int = 16  # backbone width w: 4w / 2w / w channels at 1/8, 1/4, 1/2
    heads: int = 4
    radius: int = 1  # columns each side of the projected one, for cross-attention
    optimizer_dim: int = 32
    window: int = 8
    iterations: int = 2
    search_m: float = 20.0  # the correlation searches +- search_m (east and north)
    use_transformer: bool = True  # False: seed-gp (geometry projection only)
    use_uncertainty: bool = True  # False: seed-nounc

    def to_dict(self) -> dict:
        return asdict(self)


PAPER = SeedConfig(name="paper", ground_hw=(256, 1024), sat_px=512, sat_m_per_px=0.2, width=64, heads=8,
                   optimizer_dim=128, window=8)
CPU = SeedConfig()


class SeedModel(nn.Module):
    def __init__(self, cfg: SeedConfig = CPU) -> None:
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.ground_net = VGGUNet(w)
        self.sat_net = VGGUNet(w, with_uncertainty=True)
        self.attention = GeometryGuidedCrossAttention(4 * w, cfg.heads, cfg.radius) if cfg.use_transformer else None
        chans = {8: 4 * w, 4: 2 * w, 2: w}
        # Decoder: lift F_g2s to the finer levels, with that level's GP features beside it.
        self.lift = nn.ModuleDict({str(lv): nn.Sequential(nn.Conv2d(chans[lv * 2] + chans[lv], chans[lv], 3, padding=1),
                                                          nn.ReLU(inplace=True), nn.Conv2d(chans[lv], chans[lv], 3, padding=1))
                                   for lv in (4, 2)})
        # The optimizer at 1/2 embeds with stride 2 (its map is 4x the 1/4 level's).
        self.optimizers = nn.ModuleDict({str(lv): NeuralPoseOptimizer(chans[lv], cfg.optimizer_dim, 2, cfg.heads // 2 or 1,
                                                                      cfg.window, stride=2 if lv == 2 else 1)
                                         for lv in LEVELS})

    # -- synthesis -------------------------------------------------------------------------------
    def _grid(self, level: int, device, sat_px: int | None = None) -> torch.Tensor:
        """The overhead grid of a level for a satellite input of ``sat_px`` (default: the config's)."""
        n = (sat_px or self.cfg.sat_px) // level
        return overhead_grid(n, n, self.cfg.sat_m_per_px * level, device=device)

    def synthesize(self, fg, K, R_cv, t_vc, yaw, t, upto: int, sat_px: int | None = None):
        """F_g2s at levels 8 .. ``upto`` for pose (yaw, t): dict level -> (features, mask)."""
        out = {}
        prev = None
        for lv in LEVELS:
            feat = fg[LEVELS.index(lv)]
            Kl = scale_intrinsics(K, 1.0 / lv)
            u, v, z = project_cells(Kl, R_cv, t_vc, yaw, t, self._grid(lv, feat.device, sat_px))
            gp, mask = sample_cells(feat, u, v, z)
            if lv == 8:
                if self.attention is not None:
                    f = self.attention(gp, feat, u, mask)  # keys from the columns around each cell's u
                else:
                    f = gp
            else:
                up = F.interpolate(prev, size=gp.shape[-2:], mode="bilinear", align_corners=False)
                f = self.lift[str(lv)](torch.cat([up, gp], dim=1)) * mask
            f = F.normalize(f, dim=1) * mask
            out[lv] = (f, mask)
            prev = f
            if lv == upto:
                break
        return out

    # -- forward -----------------------------------------------------------------------------------
    def forward(self, ground, sat, K, R_cv, t_vc, yaw0, search_m: float | None = None, aux_levels: tuple = (),
                score_yaw: torch.Tensor | None = None):
        """Returns dict: ``poses`` (list of [B, 3] = (yaw - yaw0 [deg], tx, ty [m]) after each update),
        ``yaw`` [B] final yaw, ``scores`` [B, N, N] correlation over the search window, ``t`` [B, 2]
        the read-out translation [m] (east, north), ``prob`` [B, N, N], and ``level_scores`` (level ->
        scores) for each coarser level in ``aux_levels`` (training supervises them; see ``train``).

        The network is fully convolutional: ``sat`` may be larger than ``cfg.sat_px`` (same m/px) to
        search further; ``search_m`` (default ``cfg.search_m``) is the correlation's half range.
        ``score_yaw`` [B] (training only, ``TrainConfig.triplet_at = "truth"``): correlate at this yaw
        instead of the optimizer's estimate."""
        cfg = self.cfg
        fg = self.ground_net(ground)
        fs, us = self.sat_net(sat)
        S = sat.shape[-1]
        B = ground.shape[0]
        yaw = yaw0.clone()
        t = torch.zeros(B, 2, dtype=ground.dtype, device=ground.device)
        poses = []
        for _ in range(cfg.iterations):
            for lv in LEVELS:
                f, m = self.synthesize(fg, K, R_cv, t_vc, yaw, t, upto=lv, sat_px=S)[lv]
                s = fs[LEVELS.index(lv)]
                d = self.optimizers[str(lv)]((f - s) * m, m)  # (dyaw deg, dx, dy)
                yaw = yaw + torch.deg2rad(d[:, 0])
                t = t + d[:, 1:]
                poses.append(torch.cat([torch.rad2deg(yaw - yaw0)[:, None], t], dim=1))
        level_scores = self.level_scores(fg, fs, us, K, R_cv, t_vc, yaw if score_yaw is None else score_yaw, search_m, S,
                                         (*aux_levels, LEVELS[-1]))
        scores = level_scores.pop(LEVELS[-1])
        lv = LEVELS[-1]
        mpp = cfg.sat_m_per_px * lv
        best = subpixel_argmax(scores.detach())  # (du, dv) px
        t_hat = torch.stack([best[:, 0] * mpp, -best[:, 1] * mpp], dim=1)
        return {"poses": poses, "yaw": yaw, "scores": scores, "prob": probability(scores.detach()), "t": t_hat,
                "level_scores": level_scores}

    def search_radius(self, level: int, search_m: float | None = None) -> int:
        """Half size [cells] of the correlation's search window at ``level``."""
        mpp = self.cfg.sat_m_per_px * level
        return max(1, int(math.ceil((self.cfg.search_m if search_m is None else search_m) / mpp)))

    def level_scores(self, fg, fs, us, K, R_cv, t_vc, yaw, search_m: float | None = None, sat_px: int | None = None,
                     levels: tuple = (LEVELS[-1],)) -> dict:
        """Correlation scores [B, N, N] per level in ``levels``: the features synthesised at the estimated
        yaw and t = 0 slid over the satellite features. The finest level (the read-out) is
        uncertainty-guided when the configuration says so; the U map lives only there."""
        B = yaw.shape[0]
        zero = torch.zeros(B, 2, dtype=yaw.dtype, device=yaw.device)
        syn = self.synthesize(fg, K, R_cv, t_vc, yaw, zero, upto=min(levels), sat_px=sat_px)
        out = {}
        for lv in levels:
            f, m = syn[lv]
            radius = self.search_radius(lv, search_m)
            n = f.shape[-1]
            h = n - 2 * radius
            if h < 4:
                raise ValueError("the tile is too small for the search range")
            c0 = (n - h) // 2
            tmpl, tm = f[..., c0:c0 + h, c0:c0 + h], m[..., c0:c0 + h, c0:c0 + h]
            scores = masked_ncc(fs[LEVELS.index(lv)], tmpl, tm, radius)
            if lv == LEVELS[-1] and self.cfg.use_uncertainty:
                scores = uncertainty_guided(scores, us, radius)
            out[lv] = scores
        return out
