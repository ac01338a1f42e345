"""The seed method's U-Net backbone: a VGG16-style encoder (conv1_1 .. conv3_3) and a decoder.

Trained from scratch (no ImageNet weights are reachable here). Feature levels 1/8, 1/4, 1/2 with
4w / 2w / w channels (the paper: w = 64, i.e. 256 / 128 / 64), each L2-normalised per pixel. The
satellite branch (``with_uncertainty=True``) adds an uncertainty head, U in (0, 1), at the finest
level (1/2), the one the correlation reads out.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _convs(c_in: int, c_out: int, n: int) -> nn.Sequential:
    layers = []
    for i in range(n):
        layers += [nn.Conv2d(c_in if i == 0 else c_out, c_out, 3, padding=1), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class VGGUNet(nn.Module):
    """Images [B, 3, H, W] (0..1) -> features per level [(B, 4w, H/8, W/8), (B, 2w, H/4, W/4), (B, w, H/2, W/2)]
    (and, with uncertainty, U [B, 1, H/2, W/2])."""

    def __init__(self, width: int = 64, with_uncertainty: bool = False) -> None:
        super().__init__()
        w = width
        self.conv1 = _convs(3, w, 2)  # 1/1
        self.conv2 = _convs(w, 2 * w, 2)  # 1/2
        self.conv3 = _convs(2 * w, 4 * w, 3)  # 1/4
        self.bottom = _convs(4 * w, 4 * w, 1)  # 1/8
        self.up1 = _convs(4 * w + 4 * w, 2 * w, 2)  # 1/4, skip from conv3
        self.up2 = _convs(2 * w + 2 * w, w, 2)  # 1/2, skip from conv2
        self.out = nn.ModuleList([nn.Conv2d(4 * w, 4 * w, 1), nn.Conv2d(2 * w, 2 * w, 1), nn.Conv2d(w, w, 1)])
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
        if self.unc is None:
            return feats
        return feats, torch.sigmoid(self.unc(d2))
