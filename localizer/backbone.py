"""The seed method's U-Net backbone: a VGG16-style encoder (conv1_1 .. conv3_3) and a decoder.

Trained from scratch (no ImageNet weights are reachable here). Feature levels 1/8, 1/4, 1/2 with
4w / 2w / w channels (the paper: w = 64, i.e. 256 / 128 / 64), each L2-normalised per pixel. The
satellite branch (``with_uncertainty=True``) adds an uncertainty head, U in (0, 1), at the finest
level (1/2), the one the correlation reads out.

With ``image_channels`` (a stand-in for the pretrained start the paper had), each level's feature is the
learned one beside three fixed image channels (local-contrast-normalised grey and its two gradients,
average-pooled to the level), each part unit length and weighted sqrt(1 - beta) / sqrt(beta), so that the
cosine of two features is (1 - beta) x the learned parts' cosine + beta x the image parts': geometry-projected
features then tell headings and shifts apart from the first step, before anything is learned.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def _convs(c_in: int, c_out: int, n: int) -> nn.Sequential:
    layers = []
    for i in range(n):
        layers += [nn.Conv2d(c_in if i == 0 else c_out, c_out, 3, padding=1), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


IMAGE_CHANNELS = 3


def _gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of [B, 1, H, W] with replicated borders."""
    r = max(1, int(3 * sigma))
    k = torch.exp(-(torch.arange(-r, r + 1, dtype=x.dtype, device=x.device) ** 2) / (2 * sigma * sigma))
    k = k / k.sum()
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1))


def image_channels(img: torch.Tensor, sigma_px: float = 6.0) -> torch.Tensor:
    """Images [B, 3, H, W] (0..1) -> [B, 3, H, W]: local-contrast-normalised grey ((g - local mean) /
    local std over a Gaussian of ``sigma_px``, as the classical matcher's) and its forward differences
    along u and v; invariant to exposure and colour shifts."""
    g = (0.299 * img[:, 0:1] + 0.587 * img[:, 1:2] + 0.114 * img[:, 2:3])
    d = g - _gaussian_blur(g, sigma_px)
    n = d / torch.sqrt(_gaussian_blur(d * d, sigma_px) + (2.0 / 255.0) ** 2)
    gu = F.pad(n[..., :, 1:] - n[..., :, :-1], (0, 1))
    gv = F.pad(n[..., 1:, :] - n[..., :-1, :], (0, 0, 0, 1))
    return torch.cat([n, gu, gv], dim=1)


def beside_image_channels(feats: list[torch.Tensor], img: torch.Tensor, beta: float) -> list[torch.Tensor]:
    """Unit-length feature maps [B, C, h, w] of ``img`` [B, 3, H, W] (any levels) -> [B, C + 3, h, w]: each
    beside :func:`image_channels` average-pooled to its level, the parts weighted sqrt(1 - ``beta``) /
    sqrt(``beta``), so that the result is unit length and a cosine of two mixes their parts' cosines."""
    fixed = image_channels(img)
    return [torch.cat([math.sqrt(1.0 - beta) * f, math.sqrt(beta) * F.normalize(
        F.avg_pool2d(fixed, img.shape[-1] // f.shape[-1]), dim=1)], dim=1) for f in feats]


class VGGUNet(nn.Module):
    """Images [B, 3, H, W] (0..1) -> features per level [(B, 4w, H/8, W/8), (B, 2w, H/4, W/4), (B, w, H/2, W/2)]
    (and, with uncertainty, U [B, 1, H/2, W/2])."""

    def __init__(self, width: int = 64, with_uncertainty: bool = False, image_weight: float = 0.0) -> None:
        """``image_weight``: beta of the fixed image channels (0: none; the learned heads then give all
        4w / 2w / w channels, else 3 fewer)."""
        super().__init__()
        w = width
        if not 0.0 <= image_weight < 1.0:
            raise ValueError(f"image_weight {image_weight}: 0 <= beta < 1")
        self.image_weight = image_weight
        k = IMAGE_CHANNELS if image_weight > 0 else 0
        self.conv1 = _convs(3, w, 2)  # 1/1
        self.conv2 = _convs(w, 2 * w, 2)  # 1/2
        self.conv3 = _convs(2 * w, 4 * w, 3)  # 1/4
        self.bottom = _convs(4 * w, 4 * w, 1)  # 1/8
        self.up1 = _convs(4 * w + 4 * w, 2 * w, 2)  # 1/4, skip from conv3
        self.up2 = _convs(2 * w + 2 * w, w, 2)  # 1/2, skip from conv2
        self.out = nn.ModuleList([nn.Conv2d(c, c - k, 1) for c in (4 * w, 2 * w, w)])
        self.unc = nn.Conv2d(w, 1, 3, padding=1) if with_uncertainty else None
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, img: torch.Tensor):
        x = (img - self.mean) / self.std
        c1 = self.conv1(x)
        c2 = self.conv2(F.max_pool2d(c1, 2))  # 1/2
        c3 = self.conv3(F.max_pool2d(c2, 2))  # 1/4
        b = self.bottom(F.max_pool2d(c3, 2))  # 1/8
        d1 = self.up1(torch.cat([F.interpolate(b, size=c3.shape[-2:], mode="bilinear", align_corners=False), c3], 1))
        d2 = self.up2(torch.cat([F.interpolate(d1, size=c2.shape[-2:], mode="bilinear", align_corners=False), c2], 1))
        levels = [b, d1, d2]
        feats = [F.normalize(head(x), dim=1) for head, x in zip(self.out, levels)]
        if self.image_weight > 0:
            feats = beside_image_channels(feats, img, self.image_weight)
        if self.unc is None:
            return feats
        return feats, torch.sigmoid(self.unc(d2))
