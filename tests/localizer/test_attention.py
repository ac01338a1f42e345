"""The geometry-guided cross-view transformer (localizer.attention): which columns each cell reads."""

import torch

from localizer.attention import GeometryGuidedCrossAttention


def test_cross_attention_reads_only_the_projected_columns():
    torch.manual_seed(0)
    att = GeometryGuidedCrossAttention(dim=16, heads=2, radius=1).eval()
    gp = torch.randn(1, 16, 4, 4)
    ground = torch.randn(1, 16, 6, 20)
    u = torch.full((1, 4, 4), 3.4)  # every cell projects to column 3: keys from columns 2, 3, 4
    mask = torch.ones(1, 1, 4, 4)
    with torch.no_grad():
        a = att(gp, ground, u, mask)
        far = ground.clone()
        far[..., 10:] = torch.randn_like(far[..., 10:])  # columns nobody projects to
        b = att(gp, far, u, mask)
        near = ground.clone()
        near[..., 3] = torch.randn_like(near[..., 3])
        c = att(gp, near, u, mask)
    assert torch.allclose(a, b, atol=1e-6)
    assert not torch.allclose(a, c, atol=1e-3)


def test_cross_attention_is_the_softmax_over_each_cells_gathered_columns():
    """The masked dense attention equals attention over an explicit gather of each cell's clamped
    window, repeated edge columns included (a cell at column 0 sees columns 0, 0, 1)."""
    torch.manual_seed(1)
    att = GeometryGuidedCrossAttention(dim=8, heads=2, radius=1).eval()
    B, C, H, W, Hg, Wg = 2, 8, 3, 4, 5, 9
    gp, ground = torch.randn(B, C, H, W), torch.randn(B, C, Hg, Wg)
    u = torch.rand(B, H, W) * (Wg - 1)
    u[0, 0, 0], u[0, 0, 1], u[1, 2, 3] = 0.2, Wg - 1.0, 0.0  # windows clamped at both edges
    with torch.no_grad():
        got = att(gp, ground, u, torch.ones(B, 1, H, W))
        # Reference: gather the (2r + 1) Hg keys / values of every cell, softmax over them per head.
        tokens = gp.flatten(2).transpose(1, 2)
        qn = att.norm_q(tokens)
        q = tokens + att.self_attn(qn, qn, qn, need_weights=False)[0]
        g = att.norm_kv(ground.flatten(2).transpose(1, 2)).reshape(B, Hg, Wg, C)
        k, v = att.k_proj(g), att.v_proj(g)
        cols = (torch.floor(u).long().reshape(B, -1, 1) + torch.arange(-1, 2)).clamp(0, Wg - 1)  # [B, N, 3]
        pick = lambda x: torch.stack([x[b][:, cols[b]].permute(1, 2, 0, 3).reshape(H * W, -1, C)  # noqa: E731
                                      for b in range(B)])  # [B, N, 3 Hg, C]
        kk, vv = pick(k), pick(v)
        qh = att.q_proj(q).reshape(B, H * W, 2, 4)
        logits = torch.einsum("bnhd,bnmhd->bnhm", qh, kk.reshape(*kk.shape[:3], 2, 4)) / 2.0
        o = torch.einsum("bnhm,bnmhd->bnhd", logits.softmax(-1), vv.reshape(*vv.shape[:3], 2, 4)).reshape(B, H * W, C)
        x = q + att.out_proj(o)
        want = (x + att.mlp(att.norm_mlp(x))).transpose(1, 2).reshape(B, C, H, W)
    assert torch.allclose(got, want, atol=1e-5)
    bias = att.column_bias(u.reshape(B, -1), Hg, Wg)
    assert torch.allclose(bias[0, 0, :Wg].exp(), torch.tensor([2.0, 1.0] + [0.0] * (Wg - 2)))  # columns 0, 0, 1


def test_attention_over_the_seen_cells_equals_attention_over_the_whole_grid():
    """Computing only the cells in the mask (the unseen ones as one zero token weighted by their number)
    gives what nn.MultiheadAttention and the masked dense cross-attention give over the whole grid, with
    the features outside the mask taken as zero."""
    import torch.nn.functional as F

    torch.manual_seed(2)
    att = GeometryGuidedCrossAttention(dim=8, heads=2, radius=1).eval()
    B, C, H, W, Hg, Wg = 3, 8, 5, 6, 4, 12
    mask = (torch.rand(B, 1, H, W) < 0.3).float()
    mask[1] = 1.0  # all seen
    mask[2, :, 1:] = 0.0  # one row seen
    gp, ground = torch.randn(B, C, H, W), torch.randn(B, C, Hg, Wg)  # nonzero outside the mask too
    u = torch.rand(B, H, W) * (Wg + 2) - 1
    with torch.no_grad():
        got = att(gp, ground, u, mask)
        tokens = (gp * mask).flatten(2).transpose(1, 2)
        qn = att.norm_q(tokens)
        q = tokens + att.self_attn(qn, qn, qn, need_weights=False)[0]
        g = att.norm_kv(ground.flatten(2).transpose(1, 2))
        heads = lambda x: x.reshape(B, x.shape[1], 2, 4).transpose(1, 2)  # noqa: E731
        o = F.scaled_dot_product_attention(heads(att.q_proj(q)), heads(att.k_proj(g)), heads(att.v_proj(g)),
                                           attn_mask=att.column_bias(u.reshape(B, -1), Hg, Wg)[:, None])
        x = q + att.out_proj(o.transpose(1, 2).reshape(B, H * W, C))
        want = (x + att.mlp(att.norm_mlp(x))).transpose(1, 2).reshape(B, C, H, W) * mask
    assert 0 < float(mask[0].mean()) < 1
    assert torch.allclose(got, want, atol=1e-5)


def test_masked_cells_are_zero():
    att = GeometryGuidedCrossAttention(dim=8, heads=2)
    mask = torch.zeros(1, 1, 3, 3)
    mask[..., 1, 1] = 1
    with torch.no_grad():
        out = att(torch.randn(1, 8, 3, 3), torch.randn(1, 8, 4, 10), torch.rand(1, 3, 3) * 9, mask)
    assert float(out[..., 0, 0].abs().sum()) == 0.0 and float(out[..., 1, 1].abs().sum()) > 0
