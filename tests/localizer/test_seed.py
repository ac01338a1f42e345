"""The seed localizer served (localizer.seed): the shipped checkpoint loads strictly and answers a query."""

import pytest

from localizer.checkpoint import load_checkpoint


def test_the_shipped_seed_checkpoint_loads_strictly_and_localizes():
    import numpy as np

    from localizer.base import Query
    from localizer.registry import CHECKPOINT_DIR, SHIPPED, make_localizer

    path = CHECKPOINT_DIR / SHIPPED["seed"]
    assert path.stat().st_size < 20 * 2**20
    ckpt = load_checkpoint(path)
    assert ckpt["config"]["model"]["name"] == "cpu" and ckpt["step"] > 0
    loc = make_localizer("seed")
    import frames

    K = frames.Intrinsics.kitti_like()
    geo = frames.TileGeoref((0.0, 0.0), 0.2, 512, 512)
    rng = np.random.default_rng(0)
    q = Query(
        rng.integers(0, 255, (128, 512, 3), dtype=np.uint8),
        rng.integers(0, 255, (512, 512, 3), dtype=np.uint8),
        geo,
        np.zeros(2),
        0.3,
        K,
        frames.CameraMount(),
    )
    fix = loc.localize(q)
    from localizer.inputs import tile_turn

    # Within the +-20 m search window, which is square in the model tile's frame (turned to the prior's heading).
    in_tile = frames.rot2(-tile_turn(loc.model.cfg, q.prior_yaw_rad)) @ (fix.xy - np.asarray(geo.center_xy))
    assert np.all(np.abs(in_tile) <= 20.5) and 0.0 <= fix.confidence <= 1.0
    assert fix.prob.shape == (512, 512) and abs(float(fix.prob.sum()) - 1.0) < 1e-4


def _query():
    import numpy as np

    import frames
    from localizer.base import Query

    rng = np.random.default_rng(1)
    ground = rng.integers(0, 255, (128, 512, 3), dtype=np.uint8)
    tile = rng.integers(0, 255, (512, 512, 3), dtype=np.uint8)
    return Query(ground, tile, frames.TileGeoref((5.0, -3.0), 0.2, 512, 512), np.array([5.0, -3.0]), 0.3,
                 frames.Intrinsics.kitti_like(), frames.CameraMount())


def test_the_seed_localizer_is_built_on_the_device_the_environment_names(monkeypatch):
    from localizer.registry import make_localizer

    monkeypatch.setenv("CVLOOP_DEVICE", "cpu")
    loc = make_localizer("seed")
    assert loc.device.type == "cpu" and next(loc.model.parameters()).device.type == "cpu"
    monkeypatch.setenv("CVLOOP_DEVICE", "abacus")
    import pytest

    from errors import CvloopError

    with pytest.raises(CvloopError, match="not a torch device"):
        make_localizer("seed")


def test_served_on_cuda_the_seed_answers_as_on_the_cpu():
    import numpy as np
    import pytest
    import torch

    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device")
    from localizer.checkpoint import model_from_checkpoint
    from localizer.registry import shipped_checkpoint
    from localizer.seed import SeedLocalizer

    q = _query()
    a = SeedLocalizer(model_from_checkpoint(shipped_checkpoint("seed"))).localize(q)
    b = SeedLocalizer(model_from_checkpoint(shipped_checkpoint("seed")), device="cuda").localize(q)
    assert np.allclose(a.xy, b.xy, atol=0.05) and abs(a.yaw_rad - b.yaw_rad) < 1e-3


def test_a_prior_frame_model_s_answer_comes_back_in_the_world(monkeypatch):
    """With tile_frame = "prior" the model answers in its turned tile's frame; the localizer's fix is that answer in
    the world: the position rotated back about the tile centre, the yaw turned back, the probability map's peak at
    the fix's position."""
    import dataclasses
    import math

    import numpy as np
    import torch

    from localizer.inputs import tile_turn
    from localizer.model import CPU, SeedModel
    from localizer.seed import SeedLocalizer

    cfg = dataclasses.replace(CPU, tile_frame="prior")
    loc = SeedLocalizer(SeedModel(cfg))
    q = _query()
    seen = {}

    def answer(ground, sat, K, R_cv, t_vc, yaw0, **kw):  # 6 m ahead, 2 m left of the prior, 3 deg to the left
        seen["yaw0"] = float(yaw0[0])
        n = 2 * loc.model.search_radius(2, kw.get("search_m")) + 1
        prob = torch.zeros(1, n, n)
        prob[0, n // 2 - 3, n // 2 - 2] = 1.0  # v up 3 cells (0.8 m) = ahead 2.4 m, u left 2 cells = left 1.6 m
        return {"t": torch.tensor([[-1.6, 2.4]]), "yaw": torch.tensor([math.pi / 2 + math.radians(3.0)]),
                "prob": prob}

    monkeypatch.setattr(loc.model, "forward", answer)
    fix = loc.localize(q)
    assert seen["yaw0"] == pytest.approx(math.pi / 2)
    fwd = np.array([math.cos(q.prior_yaw_rad), math.sin(q.prior_yaw_rad)])
    left = np.array([-fwd[1], fwd[0]])
    assert np.allclose(fix.xy, q.prior_xy + 2.4 * fwd + 1.6 * left, atol=1e-5)
    assert fix.yaw_rad == pytest.approx(q.prior_yaw_rad + math.radians(3.0), abs=1e-6)
    peak = np.unravel_index(int(np.argmax(fix.prob)), fix.prob.shape)
    assert np.allclose(q.tile_geo.xy_from_uv(np.array(peak[::-1], float)), fix.xy, atol=0.15)
    assert tile_turn(cfg, q.prior_yaw_rad) == pytest.approx(q.prior_yaw_rad - math.pi / 2)


def test_a_checkpoint_served_with_its_heading_within_the_prior_keeps_the_stated_range():
    """SeedConfig.heading_within_prior: the fix's heading lies within the query's stated range of the prior's
    (+-1 deg, a filtered fix's), the model's own heading otherwise (the forward without the bound)."""
    import dataclasses
    import math

    from localizer.checkpoint import model_from_checkpoint
    from localizer.registry import CHECKPOINT_DIR
    from localizer.seed import SeedLocalizer

    q = dataclasses.replace(_query(), rotation_range_deg=2.0)
    shipped = model_from_checkpoint(CHECKPOINT_DIR / "seed-prior-readout-basin-coarse.pt")
    assert shipped.cfg.heading_within_prior
    fixes = []
    for bound in (False, True):
        model = type(shipped)(dataclasses.replace(shipped.cfg, heading_within_prior=bound))
        model.load_state_dict(shipped.state_dict(), strict=True)
        fixes.append(SeedLocalizer(model).localize(q))
    free, held = fixes
    moved, kept = (abs(math.degrees(math.remainder(f.yaw_rad - q.prior_yaw_rad, math.tau))) for f in (free, held))
    assert moved > 1.0  # this query's optimizer turns the heading past the stated range ...
    assert kept == pytest.approx(1.0, abs=1e-4)  # ... and the bound keeps it at its edge


def test_each_later_pass_is_told_the_heading_the_one_before_reached_and_keeps_the_stated_range(monkeypatch):
    """SeedConfig.serve_passes: each pass after the first is the query with the last pass's heading as the prior's
    (kept within the stated range), so its tile is turned to that heading; the fix is the last pass's, its heading
    kept within the range about the query's prior."""
    import dataclasses
    import math

    import torch

    from localizer.inputs import tile_input, tile_turn, to_tensor
    from localizer.model import CPU, SeedModel
    from localizer.seed import SeedLocalizer

    q = _query()
    for passes, range_deg, turns_deg, final_deg in ((1, 20.0, [0], 3), (3, 20.0, [0, 3, 6], 9),
                                                    (3, 10.0, [0, 3, 5], 5)):
        cfg = dataclasses.replace(CPU, tile_frame="prior", heading_within_prior=True, serve_passes=passes)
        loc = SeedLocalizer(SeedModel(cfg))
        tiles = []

        def answer(ground, sat, K, R_cv, t_vc, yaw0, **kw):  # always 3 deg to the left of the prior told
            tiles.append(sat.clone())
            n = 2 * loc.model.search_radius(2, kw.get("search_m")) + 1
            prob = torch.full((1, n, n), 1.0 / n**2)
            return {"t": torch.zeros(1, 2), "yaw": yaw0 + math.radians(3.0), "prob": prob}

        monkeypatch.setattr(loc.model, "forward", answer)
        fix = loc.localize(dataclasses.replace(q, rotation_range_deg=range_deg))
        assert len(tiles) == passes
        for sat, turn_deg in zip(tiles, turns_deg):
            told = q.prior_yaw_rad + math.radians(turn_deg)
            want, _ = tile_input(q.tile, q.tile_geo, cfg, loc.sat_px_for(0.5 * q.search_range_m), tile_turn(cfg, told))
            assert float((sat - to_tensor([want])).abs().mean()) < 1e-3  # the turn's rounding aside
        assert math.degrees(fix.yaw_rad - q.prior_yaw_rad) == pytest.approx(final_deg, abs=1e-4)
    with pytest.raises(Exception, match="serve_passes"):
        dataclasses.replace(CPU, serve_passes=0)
