"""The neural pose optimizer: Swin-style window attention over F_g2s - F_s, then an MLP head (torch).

Input is the residual between the synthesised overhead features at the current pose and the
satellite features at one level; output is a pose update (d_yaw [deg], dx [m], dy [m]). Blocks
alternate regular and shifted windows (with the attention mask that keeps shifted windows from
mixing across the cyclic wrap), so that sizes are free (no fixed resolution baked into the layers).
The head's last layer starts at zero: an untrained optimizer leaves the pose unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _windows(x: torch.Tensor, w: int) -> torch.Tensor:
    """[B, H, W, C] -> [B * nW, w * w, C] (H, W multiples of w)."""
    B, H, W, C = x.shape
    x = x.view(B, H // w, w, W // w, w, C).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, w * w, C)


def _unwindows(x: torch.Tensor, w: int, B: int, H: int, W: int) -> torch.Tensor:
    C = x.shape[-1]
    x = x.view(B, H // w, W // w, w, w, C).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(B, H, W, C)


def _shift_mask(H: int, W: int, w: int, s: int, device) -> torch.Tensor:
    """[nW, w*w, w*w] additive mask (-inf between positions from different regions after the shift)."""
    region = torch.zeros(1, H, W, 1, device=device)
    k = 0
    for hs in (slice(0, -w), slice(-w, -s), slice(-s, None)):
        for ws in (slice(0, -w), slice(-w, -s), slice(-s, None)):
            region[:, hs, ws, :] = k
            k += 1
    r = _windows(region, w).squeeze(-1)  # [nW, w*w]
    diff = r[:, :, None] != r[:, None, :]
    return torch.zeros(diff.shape, device=device).masked_fill(diff, float("-inf"))


class SwinBlock(nn.Module):
    def __init__(self, dim: int, heads: int, window: int, shifted: bool, mlp_ratio: float = 2.0) -> None:
        super().__init__()
        self.window, self.shifted, self.heads = window, shifted, heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, int(dim * mlp_ratio)), nn.GELU(), nn.Linear(int(dim * mlp_ratio), dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, H, W, C] with H, W multiples of the window."""
        B, H, W, C = x.shape
        w = self.window
        s = w // 2 if self.shifted and min(H, W) > w else 0
        h = self.norm1(x)
        if s:
            h = torch.roll(h, (-s, -s), dims=(1, 2))
        win = _windows(h, w)  # [B nW, w w, C]
        qkv = self.qkv(win).reshape(win.shape[0], w * w, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]  # [B nW, heads, w w, d]
        mask = None
        if s:
            m = _shift_mask(H, W, w, s, x.device)  # [nW, ww, ww]
            mask = m.repeat(B, 1, 1)[:, None]
        att = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        out = self.proj(att.transpose(1, 2).reshape(win.shape[0], w * w, C))
        out = _unwindows(out, w, B, H, W)
        if s:
            out = torch.roll(out, (s, s), dims=(1, 2))
        x = x + out
        return x + self.mlp(self.norm2(x))


class NeuralPoseOptimizer(nn.Module):
    """Residual features [B, C, H, W] -> pose update [B, 3] = (d_yaw [deg], dx [m], dy [m]): the head's
    output in units of ``max_step``, bounded to +-``max_step`` by tanh when ``capped``."""

    def __init__(self, in_dim: int, dim: int = 64, depth: int = 2, heads: int = 4, window: int = 8,
                 max_step: tuple[float, float, float] = (10.0, 20.0, 20.0), stride: int = 1,
                 capped: bool = True) -> None:
        super().__init__()
        self.window = window
        self.embed = nn.Conv2d(in_dim, dim, 3, padding=1, stride=stride)  # stride > 1 for the large fine levels
        self.stride = stride
        self.capped = capped
        self.blocks = nn.ModuleList([SwinBlock(dim, heads, window, shifted=i % 2 == 1) for i in range(depth)])
        self.head = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 3))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        self.register_buffer("max_step", torch.tensor(max_step), persistent=False)

    def forward(self, residual: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        x = self.embed(residual)
        if mask is not None and self.stride > 1:
            mask = F.max_pool2d(mask, self.stride, ceil_mode=True)[..., :x.shape[-2], :x.shape[-1]]
        B, C, H, W = x.shape
        w = self.window
        ph, pw = (-H) % w, (-W) % w
        x = F.pad(x, (0, pw, 0, ph)).permute(0, 2, 3, 1)
        for blk in self.blocks:
            x = blk(x)
        x = x[:, :H, :W].permute(0, 3, 1, 2)
        if mask is not None:
            pooled = (x * mask).sum(dim=(2, 3)) / mask.sum(dim=(2, 3)).clamp(min=1.0)
        else:
            pooled = x.mean(dim=(2, 3))
        out = self.head(pooled)
        return (torch.tanh(out) if self.capped else out) * self.max_step
