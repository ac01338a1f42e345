"""The recording of a run (benchmarks.rrlog): what is logged reads back, step by step, with rerun's reader."""

import numpy as np
import pytest

import frames
from benchmarks.rrlog import SERIES, RunRecorder, blueprint, read_scalars


def test_the_series_logged_per_step_read_back_in_order_and_the_map_is_scaled(tmp_path):
    geo = frames.TileGeoref((0.0, 0.0), 0.5, 4000, 3000)
    rec = RunRecorder(tmp_path / "run.rrd", np.zeros((3000, 4000, 3), np.uint8), geo, max_map_px=2000)
    assert rec.map_scale == pytest.approx(0.5)  # the longer side brought to max_map_px
    # Errors are (longitudinal, lateral, heading); the series are named lateral first.
    for i in range(1, 4):
        rec.step(i, 0.1 * i, (i, 10 * i, 100 * i), (-i, -10 * i, -100 * i), (0, 0), (1, 1), (2, 2),
                 control={"lane_offset_m": 0.5 * i, "lane_departure": i == 2, "off_road": False, "collision": False})
    tile_geo = frames.TileGeoref((0.0, 0.0), 1.0, 64, 64)
    rec.fix(np.zeros((32, 64, 3), np.uint8), np.zeros((64, 64, 3), np.uint8), tile_geo, np.ones((64, 64), np.float32),
            (0, 0), (1, 1), (2, 2), accepted=True)
    rec.particles(np.zeros((1000, 2)))
    rec.trajectories(np.zeros((3, 2)), np.ones((3, 2)), np.full((3, 2), 2.0))
    rec.close()
    s = read_scalars(tmp_path / "run.rrd")
    assert s["/errors/lateral_m"] == [(1, 10.0), (2, 20.0), (3, 30.0)]
    assert s["/errors/longitudinal_m"] == [(1, 1.0), (2, 2.0), (3, 3.0)]
    assert s["/errors/heading_deg"] == [(1, 100.0), (2, 200.0), (3, 300.0)]
    assert s["/baseline_odometry/lateral_m"] == [(1, -10.0), (2, -20.0), (3, -30.0)]
    assert s["/control/lane_offset_m"] == [(1, 0.5), (2, 1.0), (3, 1.5)]
    assert set(SERIES) == {"lateral_m", "longitudinal_m", "heading_deg"}


def test_the_closed_control_blueprint_adds_the_lane_offset_view():
    def origins(closed: bool) -> list:
        _, side = blueprint(closed).root_container.contents  # the map | the camera, tile and series
        return [str(v.origin) for v in side.contents]

    assert origins(False) == ["camera", "tile", "errors", "baseline_odometry"]
    assert origins(True) == ["camera", "tile", "errors", "baseline_odometry", "control"]
