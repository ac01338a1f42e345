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
