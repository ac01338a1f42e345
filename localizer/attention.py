"""The geometry-guided cross-view transformer at the coarsest level (torch).

Queries: multi-head self-attention over the geometry-projected (GP) features of the overhead grid
gives scene-specific queries. Keys and values: for each overhead cell, the ground-feature columns
around the column it projects to (columns floor(u) - r .. floor(u) + r, clamped to the image, all
rows). Computed as one masked attention of every cell over the ground pixels: the keys and values
are projected once per ground pixel (never copied per cell), and the mask adds log(multiplicity) of
each column in the cell's window (0 where it is in once, -inf where it is not; a column the clamp
repeats at the image edge counts as often as it is repeated), which is exactly the softmax over the
gathered window. An MLP with a skip connection gives the synthesised overhead features F_g2s.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class GeometryGuidedCrossAttention(nn.Module):
    def __init__(self, dim: int, heads: int = 4, radius: int = 1, mlp_ratio: float = 2.0) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.radius, self.heads = radius, heads
        self.norm_q = nn.LayerNorm(dim)
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_kv = nn.LayerNorm(dim)
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, int(dim * mlp_ratio)), nn.GELU(), nn.Linear(int(dim * mlp_ratio), dim))

    def column_bias(self, u: torch.Tensor, Hg: int, Wg: int) -> torch.Tensor:
        """Attention bias [B, N, Hg Wg] of each cell over the ground pixels (row-major): log of how often
        the pixel's column is among the cell's clamped columns floor(u) - r .. floor(u) + r (-inf: never).

        ``u`` [B, N] projected column (ground-feature pixels)."""
        offs = torch.arange(-self.radius, self.radius + 1, device=u.device)
        cols = (torch.floor(u).long()[..., None] + offs).clamp(0, Wg - 1)  # [B, N, 2r + 1]
        count = F.one_hot(cols, Wg).sum(dim=-2).to(u.dtype)  # [B, N, Wg]
        return count.log()[:, :, None, :].expand(-1, -1, Hg, -1).reshape(*u.shape, Hg * Wg)

    def forward(self, gp: torch.Tensor, ground: torch.Tensor, u: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """gp [B, C, H, W], ground [B, C, Hg, Wg], u [B, H, W] projected columns, mask [B, 1, H, W]."""
        B, C, H, W = gp.shape
        heads, d = self.heads, C // self.heads
        tokens = gp.flatten(2).transpose(1, 2)  # [B, N, C]
        q = self.norm_q(tokens)
        q = tokens + self.self_attn(q, q, q, need_weights=False)[0]
        Hg, Wg = ground.shape[-2:]
        g = self.norm_kv(ground.flatten(2).transpose(1, 2))  # [B, Hg Wg, C]
        heads_of = lambda x: x.reshape(B, x.shape[1], heads, d).transpose(1, 2)  # noqa: E731  [B, h, L, d]
        bias = self.column_bias(u.reshape(B, -1), Hg, Wg)[:, None]  # [B, 1, N, Hg Wg]
        att = F.scaled_dot_product_attention(heads_of(self.q_proj(q)), heads_of(self.k_proj(g)),
                                             heads_of(self.v_proj(g)), attn_mask=bias)  # [B, h, N, d]
        x = q + self.out_proj(att.transpose(1, 2).reshape(B, H * W, C))
        x = x + self.mlp(self.norm_mlp(x))
        return x.transpose(1, 2).reshape(B, C, H, W) * mask
