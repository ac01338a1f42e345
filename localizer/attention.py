"""The geometry-guided cross-view transformer at the coarsest level (torch).

Queries: multi-head self-attention over the geometry-projected (GP) features of the overhead grid
gives scene-specific queries. Keys and values: for each overhead cell, the ground-feature columns
around the column it projects to (``radius`` columns each side, all rows) — a gather of
[B, N, (2r + 1) Hg, C], never a dense key tensor over all columns. An MLP with a skip connection
gives the synthesised overhead features F_g2s.
"""

from __future__ import annotations

import torch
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

    def gather_columns(self, ground: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Ground features [B, C, Hg, Wg] at columns floor(u) - r .. floor(u) + r of each cell.

        ``u`` [B, N] projected column (ground-feature pixels). Returns [B, N, (2r + 1) Hg, C].
        """
        B, C, Hg, Wg = ground.shape
        N = u.shape[1]
        offs = torch.arange(-self.radius, self.radius + 1, device=u.device)
        cols = (torch.floor(u).long()[..., None] + offs).clamp(0, Wg - 1)  # [B, N, K]
        g = ground.permute(0, 3, 2, 1)  # [B, Wg, Hg, C]
        idx = cols.reshape(B, -1)  # [B, N K]
        picked = torch.gather(g, 1, idx[:, :, None, None].expand(B, idx.shape[1], Hg, C))  # [B, N K, Hg, C]
        return picked.reshape(B, N, -1, C)

    def forward(self, gp: torch.Tensor, ground: torch.Tensor, u: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """gp [B, C, H, W], ground [B, C, Hg, Wg], u [B, H, W] projected columns, mask [B, 1, H, W]."""
        B, C, H, W = gp.shape
        heads, d = self.heads, C // self.heads
        tokens = gp.flatten(2).transpose(1, 2)  # [B, N, C]
        q = self.norm_q(tokens)
        q = tokens + self.self_attn(q, q, q, need_weights=False)[0]
        # Keys and values are projected once per ground pixel, then gathered per cell (cheaper than
        # projecting the (2r + 1) Hg gathered copies; the same result, as both maps act per pixel).
        g = self.norm_kv(ground.flatten(2).transpose(1, 2))  # [B, Hg Wg, C]
        to_map = lambda x: x.transpose(1, 2).reshape(ground.shape)  # noqa: E731
        k = self.gather_columns(to_map(self.k_proj(g)), u.reshape(B, -1))  # [B, N, M, C]
        v = self.gather_columns(to_map(self.v_proj(g)), u.reshape(B, -1))
        N, M = k.shape[1], k.shape[2]
        qh = self.q_proj(q).reshape(B, N, heads, d)
        logits = torch.einsum("bnhd,bnmhd->bnhm", qh, k.reshape(B, N, M, heads, d)) / d ** 0.5
        att = torch.einsum("bnhm,bnmhd->bnhd", logits.softmax(dim=-1), v.reshape(B, N, M, heads, d))
        x = q + self.out_proj(att.reshape(B, N, C))
        x = x + self.mlp(self.norm_mlp(x))
        return x.transpose(1, 2).reshape(B, C, H, W) * mask
