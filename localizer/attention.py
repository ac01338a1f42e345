"""The geometry-guided cross-view transformer at the coarsest level (torch).

Queries: multi-head self-attention over the geometry-projected (GP) features of the overhead grid
gives scene-specific queries. Keys and values: for each overhead cell, the ground-feature columns
around the column it projects to (columns floor(u) - r .. floor(u) + r, clamped to the image, all
rows). Computed as one masked attention of every cell over the ground pixels: the keys and values
are projected once per ground pixel (never copied per cell), and the mask adds log(multiplicity) of
each column in the cell's window (0 where it is in once, -inf where it is not; a column the clamp
repeats at the image edge counts as often as it is repeated), which is exactly the softmax over the
gathered window. An MLP with a skip connection gives the synthesised overhead features F_g2s.

Only the cells the camera sees (the mask; a fifth of the CPU configuration's 32 x 32 grid) are
computed. An unseen cell's features are zero, so every unseen token is the same key and value in
the self-attention: they enter as one token whose logit carries log(their number), which is the
softmax over all of them exactly; unseen cells' outputs are zero, as the mask makes them. Against
the dense form over all cells (same outputs to 5e-7): the attention's share of the seed's query
149 -> 25 ms, the query 393 -> 256 ms (both forms alternating in one process; 2 threads, an AVX2
machine, 20 queries of the default scenario).
"""

from __future__ import annotations

import math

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
        """gp [B, C, H, W], ground [B, C, Hg, Wg], u [B, H, W] projected columns, mask [B, 1, H, W]: the
        cells seen (features outside it are taken as zero). Returns [B, C, H, W], zero outside the mask."""
        B, C, H, W = gp.shape
        N = H * W
        Hg, Wg = ground.shape[-2:]
        g = self.norm_kv(ground.flatten(2).transpose(1, 2))  # [B, Hg Wg, C]
        keys, values = self.k_proj(g), self.v_proj(g)
        tokens = (gp * mask).flatten(2).transpose(1, 2)  # [B, N, C]
        seen = mask.flatten(1) > 0
        unseen = self.norm_q(tokens.new_zeros(1, 1, C))  # what every unseen (zero) token normalises to
        out = tokens.new_zeros(B, N, C)
        for b in range(B):
            idx = seen[b].nonzero().squeeze(1)
            n = int(idx.numel())
            if n == 0:
                continue
            t = tokens[b, idx][None]  # [1, n, C]
            qn = self.norm_q(t)
            if n < N:  # the N - n unseen tokens as one, weighted by their number
                kv = torch.cat([qn, unseen], dim=1)
                bias = torch.zeros(1, 1, 1, n + 1, dtype=t.dtype, device=t.device)
                bias[..., -1] = math.log(N - n)
            else:
                kv, bias = qn, None
            q = t + self._self_attention(qn, kv, bias)
            cb = self.column_bias(u[b].reshape(1, -1)[:, idx], Hg, Wg)[:, None]  # [1, 1, n, Hg Wg]
            att = F.scaled_dot_product_attention(self._heads(self.q_proj(q)), self._heads(keys[b:b + 1]),
                                                 self._heads(values[b:b + 1]), attn_mask=cb)  # [1, h, n, d]
            x = q + self.out_proj(att.transpose(1, 2).reshape(1, n, C))
            x = x + self.mlp(self.norm_mlp(x))
            out = out.index_put((torch.full_like(idx, b), idx), x[0])
        return out.transpose(1, 2).reshape(B, C, H, W)

    def _self_attention(self, q: torch.Tensor, kv: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        """``self_attn`` (nn.MultiheadAttention's weights) of queries q [1, n, C] over kv [1, m, C], with an
        additive logit ``bias`` [1, 1, 1, m] per key (or None)."""
        sa, C = self.self_attn, q.shape[-1]
        w, b = sa.in_proj_weight, sa.in_proj_bias
        o = F.scaled_dot_product_attention(self._heads(F.linear(q, w[:C], b[:C])),
                                           self._heads(F.linear(kv, w[C:2 * C], b[C:2 * C])),
                                           self._heads(F.linear(kv, w[2 * C:], b[2 * C:])), attn_mask=bias)
        return sa.out_proj(o.transpose(1, 2).reshape(1, q.shape[1], C))

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        """[1, L, C] -> [1, heads, L, C / heads]."""
        return x.reshape(1, x.shape[1], self.heads, x.shape[-1] // self.heads).transpose(1, 2)
