"""The seed model's parts: backbone levels, geometry-guided cross-attention locality."""

import pytest
import torch

from localizer.attention import GeometryGuidedCrossAttention
from localizer.backbone import VGGUNet


def test_backbone_levels_are_l2_normalised_with_uncertainty():
    net = VGGUNet(width=8, with_uncertainty=True)
    with torch.no_grad():
        feats, unc = net(torch.rand(2, 3, 64, 128))
    assert [tuple(f.shape) for f in feats] == [(2, 32, 8, 16), (2, 16, 16, 32), (2, 8, 32, 64)]
    for f in feats:
        assert torch.allclose(f.norm(dim=1), torch.ones_like(f[:, 0]), atol=1e-5)
    assert unc.shape == (2, 1, 32, 64) and float(unc.min()) > 0 and float(unc.max()) < 1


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


def test_pose_optimizer_any_size_starts_at_zero_and_learns():
    from localizer.pose_optimizer import NeuralPoseOptimizer

    torch.manual_seed(0)
    opt = NeuralPoseOptimizer(in_dim=8, dim=16, depth=2, heads=2, window=4)
    for H, W in ((16, 16), (13, 21)):
        with torch.no_grad():
            out = opt(torch.randn(2, 8, H, W), torch.ones(2, 1, H, W))
        assert out.shape == (2, 3) and float(out.abs().max()) == 0.0  # zero-initialised head
    # One batch, a few Adam steps: the update regresses a target that depends on the input.
    x = torch.randn(4, 8, 16, 16)
    target = torch.stack([x[:, 0].mean(dim=(1, 2)) * 5, x[:, 1].mean(dim=(1, 2)) * 5, torch.zeros(4)], dim=1)
    optim = torch.optim.Adam(opt.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        loss = (opt(x) - target).abs().mean()
        first = first if first is not None else float(loss.detach())
        optim.zero_grad()
        loss.backward()
        optim.step()
    assert float(loss.detach()) < 0.5 * first


def test_shifted_window_mask_blocks_wrapped_neighbours():
    from localizer.pose_optimizer import _shift_mask

    m = _shift_mask(8, 8, 4, 2, "cpu")
    assert m.shape == (4, 16, 16)
    assert torch.isinf(m[-1]).any() and not torch.isinf(m[0]).any()  # the corner window mixes regions


def test_seed_model_end_to_end_tiny():
    import dataclasses
    import math

    import frames
    from localizer.losses import KendallWeights, pose_l1, triplet
    from localizer.model import CPU, SeedModel
    from localizer.projection import camera_matrices, scale_intrinsics

    torch.manual_seed(0)
    cfg = dataclasses.replace(CPU, ground_hw=(32, 128), sat_px=128, sat_m_per_px=0.8, width=8, optimizer_dim=16,
                              window=4, search_m=16.0)
    model = SeedModel(cfg)
    K = scale_intrinsics(torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32), 128 / 512)[None]
    K = K.repeat(2, 1, 1)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    yaw0 = torch.tensor([0.3, -1.2])
    out = model(torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128), K, R_cv, t_vc, yaw0)
    assert len(out["poses"]) == 2 * 3 and out["poses"][0].shape == (2, 3)
    n = 2 * math.ceil(16.0 / 1.6) + 1
    assert out["scores"].shape == (2, n, n) and out["t"].shape == (2, 2)
    assert torch.allclose(out["prob"].sum(dim=(1, 2)), torch.ones(2))
    target = torch.tensor([[2.0, 3.0, -4.0], [-1.0, 0.0, 5.0]])
    gt_uv = torch.tensor([[n // 2 + 2, n // 2 - 2], [n // 2, n // 2 + 3]])
    loss = KendallWeights()(pose_l1(out["poses"], target), triplet(out["scores"], gt_uv))
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert len(grads) > 10 and all(torch.isfinite(g).all() for g in grads)


def test_a_larger_satellite_input_searches_further_with_the_same_weights():
    import math

    import frames
    from localizer.model import CPU, SeedModel
    from localizer.projection import camera_matrices
    from localizer.seed import SeedLocalizer

    torch.manual_seed(0)
    model = SeedModel(CPU).eval()
    K = torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32)[None] * 0.5
    K[:, 2, 2] = 1.0
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    ground = torch.rand(1, 3, *CPU.ground_hw)
    loc = SeedLocalizer(model)
    assert loc.sat_px_for(20.0) == CPU.sat_px and loc.sat_px_for(5.0) == CPU.sat_px
    S = loc.sat_px_for(50.0)
    assert S % 32 == 0 and (S - CPU.sat_px) * CPU.sat_m_per_px >= 2 * 30.0
    with torch.no_grad():
        base = model(ground, torch.rand(1, 3, CPU.sat_px, CPU.sat_px), K, R_cv, t_vc, torch.zeros(1))
        wide = model(ground, torch.rand(1, 3, S, S), K, R_cv, t_vc, torch.zeros(1), search_m=50.0)
    mpp = CPU.sat_m_per_px * 2
    assert base["scores"].shape[-1] == 2 * math.ceil(CPU.search_m / mpp) + 1
    assert wide["scores"].shape[-1] == 2 * math.ceil(50.0 / mpp) + 1
    assert float(wide["t"].abs().max()) <= 50.0 + mpp


def test_the_rotation_search_picks_the_yaw_of_the_highest_peak_refined_between_candidates(monkeypatch):
    """search_yaw with the correlation replaced by a known peak-vs-yaw curve (a parabola, which its
    quadratic refinement recovers exactly), then the real correlation end to end through forward."""
    import dataclasses
    import math

    import frames
    from localizer.model import CPU, SeedModel
    from localizer.projection import camera_matrices, scale_intrinsics

    torch.manual_seed(0)
    cfg = dataclasses.replace(CPU, ground_hw=(32, 128), sat_px=128, sat_m_per_px=0.8, width=4, heads=2,
                              optimizer_dim=8, window=4, search_m=16.0, yaw_search_deg=3.0, yaw_search_step_deg=1.0)
    assert cfg.yaw_search() == ((-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0), 4)
    assert dataclasses.replace(cfg, yaw_search_deg=0.0).yaw_search() is None
    import pytest

    from errors import CvloopError

    with pytest.raises(CvloopError, match="a level of"):
        dataclasses.replace(cfg, yaw_search_level=3)
    from localizer.seed import SeedLocalizer

    # Served: the search stays within the query's stated heading range.
    loc = SeedLocalizer(SeedModel(cfg))
    assert loc.yaw_search_for(20.0) == cfg.yaw_search() and loc.yaw_search_for(4.0)[0] == (-2.0, -1.0, 0.0, 1.0, 2.0)
    assert loc.yaw_search_for(1.0) is None
    model = SeedModel(cfg).eval()
    K = scale_intrinsics(torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32), 128 / 512)[None]
    K = K.repeat(2, 1, 1)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    yaw0 = torch.tensor([0.3, -1.2])
    best = yaw0 + torch.deg2rad(torch.tensor([1.4, -2.3]))  # what the fake curve peaks at
    ground, sat = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128)
    with torch.no_grad():
        fg = model.ground_net(ground)
        fs, us = model.sat_net(sat)
        real = SeedModel._correlate
        deltas = torch.tensor(cfg.yaw_search()[0])

        def fake(self, f, m, fs_, us_, lv, search_m=None):  # rows: query b's candidate k at b * 7 + k
            assert lv == 4 and f.shape[0] == 2 * 7
            cand = yaw0.repeat_interleave(7) + torch.deg2rad(deltas.repeat(2))
            d = torch.rad2deg(cand - best.repeat_interleave(7))
            return (-(d ** 2))[:, None, None] * torch.ones(1, 5, 5)

        monkeypatch.setattr(SeedModel, "_correlate", fake)
        got = model.search_yaw(fg, fs, us, K, R_cv, t_vc, yaw0, cfg.yaw_search()[0], 4)
        monkeypatch.setattr(SeedModel, "_correlate", real)
        assert torch.allclose(got, best, atol=1e-5)
        # Through forward with the real correlation: the heading moves at most the search's half range
        # from the optimizer's, and the read-out is taken at the searched heading.
        plain = model(ground, sat, K, R_cv, t_vc, yaw0)
        searched = model(ground, sat, K, R_cv, t_vc, yaw0, yaw_search=cfg.yaw_search())
        moved = torch.rad2deg(searched["yaw"] - plain["yaw"]).abs()
        assert bool((moved <= 3.0 + 1e-4).all())
        at = model.level_scores(fg, fs, us, K, R_cv, t_vc, searched["yaw"], None, 128, (2,))[2]
        assert torch.allclose(searched["scores"], at, atol=1e-5)
        assert math.isfinite(float(searched["t"].abs().sum()))


def test_an_overhead_map_rotated_about_the_vehicle_is_the_map_synthesised_at_the_rotated_yaw():
    """rotate_overhead (the rotation search's shortcut) against the geometry projection itself."""
    import math

    import torch.nn.functional as F

    import frames
    from localizer.model import rotate_overhead
    from localizer.projection import camera_matrices, overhead_grid, project_to_overhead, scale_intrinsics

    torch.manual_seed(0)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    K = scale_intrinsics(torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32), 256 / 1024)[None]
    feat = F.avg_pool2d(torch.rand(1, 4, 66, 258), 3, 1)  # ground features, 64 x 256
    grid = overhead_grid(128, 128, 0.8)
    t0 = torch.zeros(1, 2)
    base, _ = project_to_overhead(feat, K, R_cv, t_vc, torch.tensor([0.4]), t0, grid)
    want, seen = project_to_overhead(feat, K, R_cv, t_vc, torch.tensor([0.4 + math.radians(6)]), t0, grid)
    cos = {}
    for sign in (1, -1):
        got = rotate_overhead(base, torch.tensor([sign * math.radians(6)]))
        m = (seen > 0) & (got.abs().sum(1, keepdim=True) > 0)
        x, y = (got * m).flatten(), (want * m).flatten()
        cos[sign] = float(F.cosine_similarity(x - x.mean(), y - y.mean(), dim=0))
    assert cos[1] > 0.98 and cos[1] - cos[-1] > 0.02


def test_the_optimizers_cell_coordinates_are_in_the_estimates_frame():
    """optimizer_coords: a cell ahead of the vehicle is forward, one to its left is left, at any heading."""
    import dataclasses
    import math

    from localizer.model import CPU, SeedModel

    model = SeedModel(dataclasses.replace(CPU, optimizer_coords=True))
    n = CPU.sat_px // 8
    half = 0.5 * n * CPU.sat_m_per_px * 8
    yaw = torch.tensor([0.0, math.pi / 2])
    t = torch.tensor([[0.0, 0.0], [3.2, 0.0]])
    c = model.cell_coords(8, yaw, t)
    assert c.shape == (2, 2, n, n)
    grid = model._grid(8, "cpu")
    east = int(torch.argmin((grid[..., 0] - 9.6).abs() + grid[..., 1].abs()))  # the cell 9.6 m east of the centre
    v, u = divmod(east, n)
    assert c[0, 0, v, u] * half == pytest.approx(9.6, abs=1.7) and abs(c[0, 1, v, u] * half) < 1.7
    # heading north from (3.2, 0): that cell is 6.4 m to the right (left < 0), not ahead
    assert c[1, 1, v, u] * half == pytest.approx(-6.4, abs=1.7) and abs(c[1, 0, v, u] * half) < 1.7
    out = model(torch.rand(1, 3, 64, 256), torch.rand(1, 3, 256, 256), torch.eye(3)[None] * 100, torch.eye(3),
                torch.zeros(3), torch.zeros(1))
    assert torch.isfinite(out["t"]).all()


def test_fixed_image_channels_ignore_exposure_and_weigh_beta_in_the_cosine():
    from localizer.backbone import image_channels

    torch.manual_seed(0)
    img = torch.rand(2, 3, 32, 64) * 0.5 + 0.2
    a, b = image_channels(img), image_channels(0.8 * img + 0.1)  # darker, lifted: the same local contrast
    assert a.shape == (2, 3, 32, 64) and torch.allclose(a, b, atol=0.05)
    net = VGGUNet(8, image_weight=0.25)
    feats = net(img)
    assert [f.shape[1] for f in feats] == [32, 16, 8]  # the width's channels, 3 of them fixed
    for f in feats:
        assert torch.allclose(f.norm(dim=1), torch.ones(1), atol=1e-5)
        # The image part holds beta of the squared length: cosines add as (1 - beta) learned + beta image.
        assert torch.allclose(f[:, -3:].pow(2).sum(1), torch.full_like(f[:, 0], 0.25), atol=1e-5)
    with pytest.raises(ValueError, match="image_weight"):
        VGGUNet(8, image_weight=1.0)
