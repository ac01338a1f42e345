"""The seed model assembled (localizer.model): end to end, larger inputs, the rotation search, the optimizer inputs."""

import pytest
import torch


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


def test_an_overhead_map_moved_rigidly_is_the_map_projected_at_the_moved_pose():
    """move_overhead (``optimizer_g2s_warp``'s shortcut) against the geometry projection at a pose turned by 5 deg and
    moved 3 m east, 2 m south; the move in the wrong sense (the shift negated) agrees far less."""
    import math

    import torch.nn.functional as F

    import frames
    from localizer.model import move_overhead
    from localizer.projection import camera_matrices, overhead_grid, project_to_overhead, scale_intrinsics

    torch.manual_seed(0)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    K = scale_intrinsics(torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32), 256 / 1024)[None]
    feat = F.avg_pool2d(torch.rand(1, 4, 66, 258), 3, 1)  # ground features, 64 x 256
    grid = overhead_grid(128, 128, 0.4)
    yaw0, d, shift = torch.tensor([0.4]), torch.tensor([math.radians(5)]), torch.tensor([[3.0, -2.0]])
    base, _ = project_to_overhead(feat, K, R_cv, t_vc, yaw0, torch.zeros(1, 2), grid)
    want, seen = project_to_overhead(feat, K, R_cv, t_vc, yaw0 + d, shift, grid)
    cos, rms = {}, {}
    for sign in (1, -1):
        got = move_overhead(base, d, sign * shift, half_m=0.5 * 128 * 0.4)
        m = (seen > 0) & (got.abs().sum(1, keepdim=True) > 0)
        x, y = (got * m).flatten(), (want * m).flatten()
        cos[sign] = float(F.cosine_similarity(x - x.mean(), y - y.mean(), dim=0))
        rms[sign] = float(((x - y) ** 2).sum() / m.sum())
    assert cos[1] > 0.98 and cos[1] - cos[-1] > 0.02 and rms[1] < 0.5 * rms[-1], (cos, rms)
    same = move_overhead(base, torch.zeros(1), torch.zeros(1, 2), half_m=25.6)
    assert torch.allclose(same, base, atol=1e-5)


def test_the_warped_optimizer_view_moves_the_start_synthesis_and_synthesises_once(monkeypatch):
    """``optimizer_g2s_warp``: the 1/2 optimizer's view is the synthesis at (yaw0, t = 0) moved to its pose (at the
    start pose, that synthesis itself); a forward synthesises twice (the start and the read-out) however many updates
    the 1/2 level makes, against once more per update without it; the same weights load; without g2s levels it is
    refused."""
    import dataclasses

    from errors import CvloopError
    from localizer.model import SeedModel

    exact, K, R_cv, t_vc = _tiny_gp_model(optimizer_g2s_levels=(2,), optimizer_start="readout", iterations=2)
    warped, _, _, _ = _tiny_gp_model(optimizer_g2s_levels=(2,), optimizer_start="readout", iterations=2,
                                     optimizer_g2s_warp=True)
    warped.load_state_dict(exact.state_dict(), strict=True)
    ground, sat = torch.rand(1, 3, 32, 128), torch.rand(1, 3, 128, 128)
    yaw0 = torch.tensor([0.4])
    with torch.no_grad():
        fg = warped.ground_net(ground)
        syn0 = warped.start_synthesis(fg, K, R_cv, t_vc, yaw0, 128)
        assert set(syn0) == {8, 4, 2}
        f, m = warped.optimizer_view(fg, K, R_cv, t_vc, yaw0, torch.zeros(1, 2), 2, 128, (syn0, yaw0))
        assert torch.allclose(f, syn0[2][0], atol=1e-5) and torch.equal(m, syn0[2][1])
        t = torch.tensor([[2.0, 1.0]])
        f, m = warped.optimizer_view(fg, K, R_cv, t_vc, yaw0 + 0.05, t, 2, 128, (syn0, yaw0))
        f_exact, m_exact = exact.optimizer_view(fg, K, R_cv, t_vc, yaw0 + 0.05, t, 2, 128)
        assert not torch.allclose(f, f_exact) and 0.5 < float(m.mean() / m_exact.mean()) < 1.5
        calls = {}
        real = SeedModel.synthesize

        def counted(self, *a, **k):
            calls[self] = calls.get(self, 0) + 1
            return real(self, *a, **k)

        monkeypatch.setattr(SeedModel, "synthesize", counted)
        for model in (warped, exact):
            out = model(ground, sat, K, R_cv, t_vc, yaw0)
            assert len(out["poses"]) == 6 and torch.isfinite(out["t"]).all()
    assert calls[warped] == 2 and calls[exact] == 2 + 2, calls
    with pytest.raises(CvloopError, match="optimizer_g2s_warp"):
        dataclasses.replace(warped.cfg, optimizer_g2s_levels=())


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


def _tiny_gp_model(**fields):
    """A tiny seed model (eval mode, seed 0) whose optimizer compares GP features, with ``fields`` set; and
    (K [1, 3, 3], R_cv, t_vc) for its 32 x 128 ground input."""
    import dataclasses

    import frames
    from localizer.model import CPU, SeedModel
    from localizer.projection import camera_matrices, scale_intrinsics

    torch.manual_seed(0)
    cfg = dataclasses.replace(CPU, ground_hw=(32, 128), sat_px=128, sat_m_per_px=0.8, width=8, optimizer_dim=16,
                              window=4, search_m=16.0, optimizer_input="gp", **fields)
    K = scale_intrinsics(torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32), 128 / 512)[None]
    return SeedModel(cfg).eval(), K, *camera_matrices(frames.CameraMount())


def _a_view(model, K, R_cv, t_vc):
    """Random ground features, a pose (yaw 0.4 rad, t = (1, -2) m) and the optimizer's view there at 1/4:
    (fg, yaw, t, f, m)."""
    fg = model.ground_net(torch.rand(1, 3, 32, 128))
    yaw, t = torch.tensor([0.4]), torch.tensor([[1.0, -2.0]])
    return (fg, yaw, t, *model.optimizer_view(fg, K, R_cv, t_vc, yaw, t, 4))


def test_the_heading_terms_step_towards_the_heading_the_satellite_features_were_made_at():
    """optimizer_gradient: with satellite features that are the ground's projected at a heading 2 deg off, the
    Gauss-Newton step -sum(g) / sum(h) over the cells goes that way (and not past twice as far); g = 0 at the
    truth (r = 0), h >= 0, and the model runs with the two extra channels."""
    import math

    model, K, R_cv, t_vc = _tiny_gp_model(optimizer_gradient=True)
    with torch.no_grad():
        fg, yaw, t, f, m = _a_view(model, K, R_cv, t_vc)
        for off in (2.0, -2.0):
            s, ms = model.optimizer_view(fg, K, R_cv, t_vc, yaw + math.radians(off), t, 4)
            gh = model.heading_terms(fg, K, R_cv, t_vc, yaw, t, 4, None, (f - s) * m * ms, m * ms)
            assert float(gh[:, 1].min()) >= 0.0
            step = -float(gh[:, 0].sum()) / float(gh[:, 1].sum())
            assert 0.0 < step / off < 2.0
        at_truth = model.heading_terms(fg, K, R_cv, t_vc, yaw, t, 4, None, torch.zeros_like(f), m)
        assert float(at_truth[:, 0].abs().max()) == 0.0
        out = model(torch.rand(1, 3, 32, 128), torch.rand(1, 3, 128, 128), K, R_cv, t_vc, torch.tensor([0.3]))
    assert torch.isfinite(out["t"]).all() and len(out["poses"]) == 2 * 3


def test_the_heading_profile_peaks_at_the_heading_the_satellite_features_were_made_at():
    """optimizer_heading_profile: with satellite features that are the ground's projected 4 deg off the current
    heading, the profile's cell sum peaks at that offset (channel n + 2 of 2n + 1, 2 deg apart); its centre is the
    match at the heading itself; the model runs with the extra channels, and a negative n is refused."""
    import dataclasses
    import math

    from errors import CvloopError
    from localizer.model import PROFILE_STEP_DEG

    n = 3
    model, K, R_cv, t_vc = _tiny_gp_model(optimizer_heading_profile=n)
    cfg = model.cfg
    with torch.no_grad():
        fg, yaw, t, f, m = _a_view(model, K, R_cv, t_vc)
        s, _ = model.optimizer_view(fg, K, R_cv, t_vc, yaw + math.radians(2 * PROFILE_STEP_DEG), t, 4)
        p = model.heading_profile(fg, s, K, R_cv, t_vc, yaw, t, 4, None, f, m)
        assert p.shape == (1, 2 * n + 1, *f.shape[-2:])
        assert int(p.sum((2, 3)).argmax()) == n + 2
        assert torch.allclose(p[:, n : n + 1], (f * s).sum(1, keepdim=True) * m)
        out = model(torch.rand(1, 3, 32, 128), torch.rand(1, 3, 128, 128), K, R_cv, t_vc, torch.tensor([0.3]))
    assert torch.isfinite(out["t"]).all() and len(out["poses"]) == 2 * 3
    with pytest.raises(CvloopError, match="optimizer_heading_profile"):
        dataclasses.replace(cfg, optimizer_heading_profile=-1)


def test_the_optimizer_starts_at_the_read_outs_translation_when_told():
    """optimizer_start: "prior" starts the updates at t = 0; "readout" at the correlation's peak at the prior's
    heading (an untrained optimizer's updates are zero, so every pose it gives is that start, and the final
    read-out at the unchanged heading finds the same peak); another value is refused."""
    import dataclasses

    from errors import CvloopError

    ground, sat, yaw0 = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128), torch.tensor([0.3, -1.1])
    starts = {}
    for start in ("prior", "readout"):
        model, K, R_cv, t_vc = _tiny_gp_model(optimizer_start=start)
        K = K.repeat(2, 1, 1)
        with torch.no_grad():
            out = model(ground, sat, K, R_cv, t_vc, yaw0)
            fg, (fs, us) = model.ground_net(ground), model.sat_net(sat)
            peak = model.readout_translation(model.level_scores(fg, fs, us, K, R_cv, t_vc, yaw0)[2])
        starts[start] = out["poses"][0][:, 1:]
        assert all(torch.equal(p[:, 1:], starts[start]) for p in out["poses"])
        assert torch.allclose(out["t"], peak)
    assert float(starts["prior"].abs().max()) == 0.0
    assert torch.allclose(starts["readout"], peak) and float(peak.abs().max()) > 0.0
    with pytest.raises(CvloopError, match="optimizer_start"):
        dataclasses.replace(model.cfg, optimizer_start="truth")


def test_each_round_restarts_at_the_read_out_at_the_heading_the_last_one_reached_when_told(monkeypatch):
    """round_readout: the second round's first update starts from the read-out's translation at the heading the
    first round ended at (not from where the first round's updates left the translation); the first round is the
    same with or without it; the same weights load; without the read-out start it is refused."""
    import dataclasses

    from errors import CvloopError
    from localizer.model import SeedModel

    plain, K, R_cv, t_vc = _tiny_gp_model(optimizer_start="readout", optimizer_levels=(8,), iterations=2,
                                          optimizer_coords=True)
    torch.manual_seed(1)
    with torch.no_grad():
        for p in plain.optimizers.parameters():  # an untrained optimizer's updates are zero
            p.add_(0.05 * torch.randn_like(p))
    again = SeedModel(dataclasses.replace(plain.cfg, round_readout=True)).eval()
    again.load_state_dict(plain.state_dict(), strict=True)
    ground, sat, yaw0 = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128), torch.tensor([0.3, -1.1])
    K = K.repeat(2, 1, 1)
    seen = []  # the translation each 1/8 update starts from
    real = SeedModel.cell_coords

    def recorded(self, level, yaw, t, sat_px=None):
        seen.append(t.clone())
        return real(self, level, yaw, t, sat_px)

    monkeypatch.setattr(SeedModel, "cell_coords", recorded)
    with torch.no_grad():
        a = plain(ground, sat, K, R_cv, t_vc, yaw0)["poses"]
        b = again(ground, sat, K, R_cv, t_vc, yaw0)["poses"]
        fg, (fs, us) = again.ground_net(ground), again.sat_net(sat)
        yaw1 = yaw0 + torch.deg2rad(b[0][:, 0])
        peak = again.readout_translation(again.level_scores(fg, fs, us, K, R_cv, t_vc, yaw1)[2])
    assert len(seen) == 4 and len(a) == len(b) == 2
    assert torch.allclose(a[0], b[0], atol=1e-6)  # the first round alike
    assert torch.allclose(seen[1], a[0][:, 1:], atol=1e-6)  # without: from the first round's translation
    assert torch.allclose(seen[3], peak, atol=1e-5)  # with: from the read-out at the first round's heading
    assert float((peak - b[0][:, 1:]).abs().max()) > 1e-3
    with pytest.raises(CvloopError, match="round_readout"):
        dataclasses.replace(again.cfg, optimizer_start="prior")


def test_a_pulled_start_begins_that_share_of_the_way_from_the_read_out_to_the_given_translation(monkeypatch):
    """start_pull (TrainConfig.start_toward_truth): the first update starts at the read-out + share * (t - read-out)
    for each sample (share 0: the read-out itself, 1: the given translation)."""
    from localizer.model import SeedModel

    model, K, R_cv, t_vc = _tiny_gp_model(optimizer_start="readout", optimizer_levels=(8,), iterations=1,
                                          optimizer_coords=True)
    ground, sat, yaw0 = torch.rand(3, 3, 32, 128), torch.rand(3, 3, 128, 128), torch.tensor([0.3, -1.1, 0.2])
    K = K.repeat(3, 1, 1)
    seen = []
    real = SeedModel.cell_coords

    def recorded(self, level, yaw, t, sat_px=None):
        seen.append(t.clone())
        return real(self, level, yaw, t, sat_px)

    monkeypatch.setattr(SeedModel, "cell_coords", recorded)
    share, t = torch.tensor([0.0, 0.5, 1.0]), torch.tensor([[3.0, -2.0], [-4.0, 1.5], [2.5, 2.5]])
    with torch.no_grad():
        model(ground, sat, K, R_cv, t_vc, yaw0)
        model(ground, sat, K, R_cv, t_vc, yaw0, start_pull=(share, t))
        fg, (fs, us) = model.ground_net(ground), model.sat_net(sat)
        peak = model.readout_translation(model.level_scores(fg, fs, us, K, R_cv, t_vc, yaw0)[2])
    assert len(seen) == 2
    assert torch.allclose(seen[0], peak, atol=1e-5)
    assert torch.allclose(seen[1], peak + share[:, None] * (t - peak), atol=1e-5)
    assert float((seen[1][2] - seen[0][2]).abs().max()) > 1e-2  # the pull moved the start


def test_serving_with_fewer_optimizer_levels_skips_those_updates_and_keeps_the_others():
    """optimizer_levels (8, 2): the updates of the 1/4 optimizer are not made (two a round fewer poses), and the
    remaining ones are what the full model gives with that optimizer's output zeroed
    (``localizer.diagnose.poses_without_level``); the same weights load into both; a level outside LEVELS is
    refused."""
    import dataclasses

    from errors import CvloopError
    from localizer.diagnose import poses_without_level
    from localizer.model import SeedModel

    full, K, R_cv, t_vc = _tiny_gp_model(optimizer_start="readout")
    torch.manual_seed(1)
    with torch.no_grad():
        for p in full.optimizers.parameters():  # an untrained optimizer's updates are zero
            p.add_(0.05 * torch.randn_like(p))
    part = SeedModel(dataclasses.replace(full.cfg, optimizer_levels=(8, 2))).eval()
    part.load_state_dict(full.state_dict(), strict=True)
    ground, sat, yaw0 = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128), torch.tensor([0.3, -1.1])
    K = K.repeat(2, 1, 1)
    with torch.no_grad():
        skipped = poses_without_level(full, 4, ground, sat, K, yaw0, R_cv, t_vc)
        made = part(ground, sat, K, R_cv, t_vc, yaw0)["poses"]
    assert len(skipped) == 3 * full.cfg.iterations and len(made) == 2 * full.cfg.iterations
    kept = [i for i in range(len(skipped)) if i % 3 != 1]  # each round: 1/8, 1/4, 1/2
    assert all(torch.allclose(made[j], skipped[i], atol=1e-5) for j, i in enumerate(kept))
    assert float((made[-1] - made[0]).abs().max()) > 1e-3  # the updates moved the pose
    with pytest.raises(CvloopError, match="optimizer_levels"):
        dataclasses.replace(full.cfg, optimizer_levels=(16,))


def test_the_heading_is_kept_within_the_stated_range_before_the_read_out():
    """yaw_range_deg: the optimizer's heading clamped to yaw0 +- the range (a query told its heading to +-1 deg),
    the translation read out at the clamped heading; a range wider than the moves leaves the answer as it was."""
    full, K, R_cv, t_vc = _tiny_gp_model(optimizer_start="readout")
    torch.manual_seed(1)
    with torch.no_grad():
        for p in full.optimizers.parameters():  # an untrained optimizer's updates are zero
            p.add_(0.05 * torch.randn_like(p))
    ground, sat, yaw0 = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128), torch.tensor([0.3, -1.1])
    K = K.repeat(2, 1, 1)
    with torch.no_grad():
        free = full(ground, sat, K, R_cv, t_vc, yaw0)
        moved = torch.rad2deg(free["yaw"] - yaw0)
        bound = 0.5 * float(moved.abs().min())
        assert bound > 1e-3  # both headings moved, by more than the bound
        held = full(ground, sat, K, R_cv, t_vc, yaw0, yaw_range_deg=bound)
        wide = full(ground, sat, K, R_cv, t_vc, yaw0, yaw_range_deg=2.0 * float(moved.abs().max()))
        fg, (fs, us) = full.ground_net(ground), full.sat_net(sat)
        at = full.level_scores(fg, fs, us, K, R_cv, t_vc, held["yaw"], None, 128, (2,))[2]
    assert torch.allclose(torch.rad2deg(held["yaw"] - yaw0), bound * torch.sign(moved), atol=1e-4)
    assert torch.allclose(held["scores"], at, atol=1e-5)
    assert torch.equal(wide["yaw"], free["yaw"]) and torch.equal(wide["t"], free["t"])


def test_a_prior_stated_within_heading_kept_within_deg_keeps_its_heading():
    """heading_kept_within_deg: a query told its heading within +- that keeps the prior's heading, the translation
    read out there; a wider stated range is clamped as before; the option needs heading_within_prior."""
    import dataclasses

    from errors import CvloopError

    free_model, K, R_cv, t_vc = _tiny_gp_model(optimizer_start="readout")
    torch.manual_seed(1)
    with torch.no_grad():
        for p in free_model.optimizers.parameters():  # an untrained optimizer's updates are zero
            p.add_(0.05 * torch.randn_like(p))
    cfg = dataclasses.replace(free_model.cfg, heading_within_prior=True, heading_kept_within_deg=1.0)
    model = type(free_model)(cfg)
    model.load_state_dict(free_model.state_dict(), strict=True)
    ground, sat, yaw0 = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128), torch.tensor([0.3, -1.1])
    K = K.repeat(2, 1, 1)
    with torch.no_grad():
        moved = torch.rad2deg(free_model(ground, sat, K, R_cv, t_vc, yaw0)["yaw"] - yaw0)
        assert float(moved.abs().min()) > 1e-3  # the optimizer turns both headings
        kept = model(ground, sat, K, R_cv, t_vc, yaw0, yaw_range_deg=1.0)
        fg, (fs, us) = model.ground_net(ground), model.sat_net(sat)
        at_prior = model.level_scores(fg, fs, us, K, R_cv, t_vc, yaw0, None, 128, (2,))[2]
        bound = 1.0 + float(moved.abs().max())  # wider than the option and than the moves: the optimizer's own
        wide = model(ground, sat, K, R_cv, t_vc, yaw0, yaw_range_deg=bound)
        free = free_model(ground, sat, K, R_cv, t_vc, yaw0, yaw_range_deg=bound)
    assert torch.equal(kept["yaw"], yaw0) and torch.allclose(kept["scores"], at_prior, atol=1e-5)
    assert torch.equal(wide["yaw"], free["yaw"]) and torch.equal(wide["t"], free["t"])
    with pytest.raises(CvloopError, match="heading_kept_within_deg"):
        dataclasses.replace(free_model.cfg, heading_kept_within_deg=1.0)  # without heading_within_prior


def test_the_optimizer_image_channels_reach_the_pose_optimizer_and_not_the_read_out():
    """optimizer_image: the optimizer's ground and satellite levels are the learned ones (weighted sqrt(1 - beta))
    beside three fixed image channels (beta of the squared length), its first convolution takes them; the start
    and the read-out are those of the same weights without them; with a non-zero head the updates move with
    the image channels' weights; ``optimizer_image_levels`` limits them to its levels; a transformer view, image
    channels in the backbone as well or a level the model has not are refused."""
    import dataclasses

    from errors import CvloopError

    ground, sat, yaw0 = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128), torch.tensor([0.3, -1.1])
    plain, K, R_cv, t_vc = _tiny_gp_model(optimizer_start="readout")
    img, _, _, _ = _tiny_gp_model(optimizer_start="readout", optimizer_image=0.25)
    shared = {k: v for k, v in plain.state_dict().items() if not k.startswith("optimizers.")}
    img.load_state_dict(shared, strict=False)
    K = K.repeat(2, 1, 1)
    with torch.no_grad():
        fg, (fs, _) = img.ground_net(ground), img.sat_net(sat)
        fg_o, fs_o = img.optimizer_inputs(fg, fs, ground, sat)
        for f, f_o in zip(fg + fs, fg_o + fs_o):
            assert f_o.shape[1] == f.shape[1] + 3
            assert torch.allclose(f_o[:, :-3], 0.75 ** 0.5 * f)
            assert torch.allclose(f_o[:, -3:].pow(2).sum(1), torch.full_like(f[:, 0], 0.25), atol=1e-5)
        assert img.optimizers["4"].embed.in_channels == plain.optimizers["4"].embed.in_channels + 3
        a, b = plain(ground, sat, K, R_cv, t_vc, yaw0), img(ground, sat, K, R_cv, t_vc, yaw0)
        assert torch.equal(a["scores"], b["scores"]) and torch.equal(a["poses"][-1], b["poses"][-1])
        opt = img.optimizers["4"]
        torch.nn.init.normal_(opt.head[-1].weight, std=0.1)  # a head that answers
        with_image = img(ground, sat, K, R_cv, t_vc, yaw0)["poses"][1]
        c = fg[1].shape[1]  # the learned channels at 1/4; the residual's next three are the image channels'
        opt.embed.weight[:, c:c + 3] = 0.0
        without = img(ground, sat, K, R_cv, t_vc, yaw0)["poses"][1]
        assert not torch.allclose(with_image, without)
    fine, _, _, _ = _tiny_gp_model(optimizer_image=0.25, optimizer_image_levels=(2,))  # at the finest level alone
    fg_o, fs_o = fine.optimizer_inputs(fg, fs, ground, sat)
    assert all(a is b for a, b in zip(fg_o[:2] + fs_o[:2], fg[:2] + fs[:2]))
    assert fg_o[2].shape[1] == fg[2].shape[1] + 3 and fs_o[2].shape[1] == fs[2].shape[1] + 3
    assert [fine.optimizers[k].embed.in_channels - plain.optimizers[k].embed.in_channels for k in "842"] == [0, 0, 3]
    for bad in ({"optimizer_input": "g2s"}, {"image_weight": 0.5}, {"optimizer_image_levels": (16,)}):
        with pytest.raises(CvloopError, match="optimizer_image"):
            dataclasses.replace(img.cfg, **bad)


def test_an_optimizer_level_told_to_compares_f_g2s_and_the_others_the_projection():
    """``optimizer_g2s_levels``: under ``optimizer_input = "gp"`` the named level's optimizer view is F_g2s
    synthesised at its pose (the transformer and the lift), the others' the plain projection; the same weights
    load either way; a level the model has not, a "g2s" model, or a level that also takes image channels are
    refused."""
    import dataclasses

    from errors import CvloopError

    gp, K, R_cv, t_vc = _tiny_gp_model()
    mixed, _, _, _ = _tiny_gp_model(optimizer_g2s_levels=(2,))
    mixed.load_state_dict(gp.state_dict(), strict=True)
    ground = torch.rand(1, 3, 32, 128)
    yaw, t = torch.tensor([0.4]), torch.tensor([[1.5, -2.0]])
    with torch.no_grad():
        fg = mixed.ground_net(ground)
        syn = mixed.synthesize(fg, K, R_cv, t_vc, yaw, t, upto=2)
        for lv in (8, 4, 2):
            f, m = mixed.optimizer_view(fg, K, R_cv, t_vc, yaw, t, lv)
            want = syn[lv] if lv == 2 else gp.project(fg, K, R_cv, t_vc, yaw, t, lv)
            assert torch.equal(f, want[0]) and torch.equal(m, want[1]), lv
        assert not torch.allclose(mixed.optimizer_view(fg, K, R_cv, t_vc, yaw, t, 2)[0],
                                  gp.optimizer_view(fg, K, R_cv, t_vc, yaw, t, 2)[0])
    for bad in ({"optimizer_g2s_levels": (16,)}, {"optimizer_input": "g2s"},
                {"optimizer_image": 0.25, "optimizer_image_levels": (2,)}):
        with pytest.raises(CvloopError, match="optimizer_g2s_levels"):
            dataclasses.replace(mixed.cfg, **bad)


def test_a_device_name_is_a_torch_device_or_a_clear_error(monkeypatch):
    from errors import CvloopError
    from localizer.model import torch_device

    monkeypatch.delenv("CVLOOP_DEVICE", raising=False)
    assert torch_device() == torch.device("cpu") and torch_device("cpu") == torch.device("cpu")
    monkeypatch.setenv("CVLOOP_DEVICE", "cpu")
    assert torch_device() == torch.device("cpu")
    for bad, why in (("abacus", "not a torch device"), ("meta", "runs on 'cpu' or 'cuda'"),
                     (f"cuda:{torch.cuda.device_count()}", "no such CUDA device")):
        with pytest.raises(CvloopError, match=why):
            torch_device(bad)
