"""The world builder (sim.world): extent, dressing, save / reload and its cache."""

import numpy as np
import pytest

from sim.world import SolidKind, load_world


def test_world_has_a_stated_extent_around_its_network(small_world):
    xmin, ymin, xmax, ymax = small_world.extent
    nx0, ny0, nx1, ny1 = small_world.network.bbox
    assert xmin < nx0 and ymin < ny0 and xmax > nx1 and ymax > ny1
    h, w = small_world.mats.shape
    assert w * small_world.raster.m_per_px == pytest.approx(xmax - xmin)
    assert h * small_world.raster.m_per_px == pytest.approx(ymax - ymin)


def test_world_is_dressed(small_world):
    s = small_world.stats
    assert s["buildings"] > 10 and s["trees"] > 10 and s["poles"] > 5 and s["parked_cars"] > 5
    from sim.materials import Mat

    present = set(np.unique(small_world.mats).tolist())
    for m in (Mat.ASPHALT, Mat.WHITE, Mat.SIDEWALK, Mat.KERB, Mat.GRASS, Mat.PATCH, Mat.CRACK, Mat.FOUNDATION):
        assert int(m) in present, m.name
    # Parked cars differ between the ground time and the satellite time.
    assert len(small_world.sat_cars) > 0
    n_ground_cars = int(np.sum(small_world.solids.kind == SolidKind.CAR_BODY))
    assert n_ground_cars == s["parked_cars"]


def test_save_and_reload_round_trip(small_world, tmp_path):
    path = small_world.save(tmp_path / "w.npz")
    back = load_world(path)
    assert back.spec == small_world.spec and back.extent == small_world.extent
    assert np.array_equal(back.mats, small_world.mats)
    for k, v in small_world.solids.arrays().items():
        assert np.array_equal(getattr(back.solids, k), v), k
    assert back.network.total_length_m == pytest.approx(small_world.network.total_length_m)


def reload_world_in_cache(t: dict) -> dict:
    import os

    os.environ["CVLOOP_CACHE"] = t["cache"]
    return {"edges": len(load_world(t["path"]).network.edges)}


def test_reloading_a_world_in_other_processes_reuses_one_cache_entry(small_world, tmp_path):
    """The entry is named by a checksum of the network: hash() of bytes, salted per process, named a
    new entry in every process that loaded the world."""
    from benchmarks.fanout import fan_out

    path, cache = small_world.save(tmp_path / "w.npz"), tmp_path / "cache"
    tasks = [{"cache": str(cache), "path": str(path)} for _ in range(2)]
    rows = fan_out(reload_world_in_cache, tasks, workers=2, progress=False)
    assert [r["edges"] for r in rows] == [len(small_world.network.edges)] * 2
    entries = list((cache / "nets").iterdir())
    assert len(entries) == 1 and (entries[0] / "net.net.xml").read_bytes() == small_world.net_xml
