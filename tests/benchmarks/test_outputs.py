"""An episode's outputs (benchmarks.outputs) from constructed step records: the summary's figures, the
series and TUM files line by line, the plot and the report."""

import json
import math

import numpy as np
import pytest

import frames
from benchmarks.outputs import SERIES, summarise, write_outputs
from interfaces import Pose
from sim.loop import FixCounts, StepInfo
from tests.worlds import small


def _rows(n=50):
    """The truth driving east at 10 m/s; the estimate 0.5 m left of it; odometry drifting 1 cm a step north."""
    rows = []
    for k in range(n):
        truth = Pose(np.array([1.0 * k, 0.0]), 0.0)
        est = Pose(np.array([1.0 * k, 0.5]), 0.0)
        odo = Pose(np.array([1.0 * k, 0.01 * k]), 0.0)
        e = frames.pose_errors(est.xy, est.yaw_rad, truth.xy, truth.yaw_rad)
        o = frames.pose_errors(odo.xy, odo.yaw_rad, truth.xy, truth.yaw_rad)
        fix = (0.0, 0.5, 0.0) if k % 10 == 5 else None
        rows.append(StepInfo(0.1 * k, truth, est, odo, 1.0 * k, tuple(map(float, e)), tuple(map(float, o)),
                             fix_applied=True if fix else None, fix_error=fix))
    return rows


def test_the_summary_the_series_and_the_trajectories_say_what_the_steps_were(tmp_path):
    rows = _rows()
    counts = FixCounts(attempted=5, accepted=5)
    s = summarise(small(), "test", 3, rows, counts, [10.0, 12.0], [1.0, 3.0], {"complete": True, "error": None})
    assert s["errors"]["lateral_m"]["median"] == pytest.approx(0.5) and s["errors"]["longitudinal_m"]["max"] == 0.0
    assert s["baseline_odometry"]["position_m"]["final"] == pytest.approx(0.49)
    assert s["single_fix"]["lateral_m"]["median"] == pytest.approx(0.5) and s["distance_m"] == 49.0
    assert s["timing"] == {"localizer_ms_median": 11.0, "step_ms_median": 2.0}
    assert s["fixes"] == {"attempted": 5, "accepted": 5, "rejected": 0} and s["complete"] is True
    odo_rmse = math.sqrt(np.mean([(0.01 * k) ** 2 for k in range(50)]))
    assert s["drift_reduction"] == pytest.approx(odo_rmse / 0.5)
    write_outputs(tmp_path, s, rows, None)
    assert json.loads((tmp_path / "summary.json").read_text())["seed"] == 3
    lines = (tmp_path / "series.csv").read_text().splitlines()
    assert lines[0].split(",")[: len(SERIES)] == list(SERIES) and len(lines) == 51
    row5 = dict(zip(lines[0].split(","), lines[6].split(",")))
    assert float(row5["lateral_m"]) == 0.5 and row5["fix_applied"] == "1" and float(row5["fix_lateral_m"]) == 0.5
    tum = (tmp_path / "estimate.tum").read_text().splitlines()
    assert len(tum) == 50 and tum[10].split() == ["1.000", "10.0000", "0.5000", "0.0", "0.0", "0.0",
                                                 "0.00000000", "1.00000000"]
    assert (tmp_path / "errors.png").stat().st_size > 10_000
    report = (tmp_path / "report.md").read_text()
    assert "| lateral_m | test | 0.50 |" in report and "5 attempted, 5 accepted, 0 rejected" in report
