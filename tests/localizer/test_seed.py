"""The seed localizer served (localizer.seed): the shipped checkpoint loads strictly and answers a query."""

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
    assert np.all(np.abs(fix.xy) <= 20.5) and 0.0 <= fix.confidence <= 1.0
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
