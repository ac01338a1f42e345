"""Route metrics: APE, RPE and the drift rates, against closed forms and against evo on a run's TUM files."""

import json

import numpy as np
import pytest

from benchmarks.metrics import ape, rpe, segment_pairs
from tests.benchmarks.test_run import run_dir  # noqa: F401  (the fixture: an oracle run of 300 m)


def _straight(n=251):
    x = np.arange(n, dtype=float)  # 1 m steps east
    return np.column_stack([x, np.zeros(n), np.zeros(n)])


def test_a_constant_sideways_offset_is_all_ape_and_no_rpe():
    truth = _straight()
    est = truth + [0.0, 0.5, 0.0]
    a = ape(truth[:, :2], est[:, :2])
    assert a == pytest.approx({"rmse": 0.5, "mean": 0.5, "median": 0.5, "max": 0.5})
    r = rpe(truth, est)
    assert r["pairs"] == 2 and r["translation_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert r["t_rel_pct"] == pytest.approx(0.0, abs=1e-12)


def test_a_one_percent_scale_error_is_one_percent_t_rel_and_a_heading_drift_is_r_rel():
    truth = _straight()
    est = truth.copy()
    est[:, 0] *= 1.01  # the odometer reads 1 % long
    r = rpe(truth, est)
    assert [tuple(p) for p in segment_pairs(truth[:, :2])] == [(0, 100), (100, 200)]
    assert r["translation_mean_m"] == pytest.approx(1.0) and r["t_rel_pct"] == pytest.approx(1.0)
    assert r["rotation_mean_deg"] == pytest.approx(0.0, abs=1e-12)
    turning = truth.copy()
    turning[:, 2] = np.radians(0.02 * truth[:, 0])  # the estimate's heading drifts 2 deg / 100 m, position exact
    r = rpe(truth, turning)
    assert r["rotation_mean_deg"] == pytest.approx(2.0) and r["r_rel_deg_per_100m"] == pytest.approx(2.0)
    assert ape(truth[:, :2], turning[:, :2])["max"] == 0.0


def test_ape_and_rpe_of_a_run_match_evo_on_its_tum_files(run_dir):  # noqa: F811
    evo = pytest.importorskip("evo")  # in the test extra
    from evo.core import metrics
    from evo.core.units import Unit
    from evo.tools import file_interface

    assert evo is not None
    s = json.loads((run_dir / "summary.json").read_text())
    ref = file_interface.read_tum_trajectory_file(str(run_dir / "groundtruth.tum"))
    for track, name in (("estimate", "estimate.tum"), ("odometry", "odometry.tum")):
        est = file_interface.read_tum_trajectory_file(str(run_dir / name))
        a = metrics.APE(metrics.PoseRelation.translation_part)
        a.process_data((ref, est))
        ours = s["trajectory"][track]
        for k in ("rmse", "mean", "median", "max"):  # the TUM files hold 0.1 mm
            assert ours["ape_m"][k] == pytest.approx(a.get_statistic(getattr(metrics.StatisticsType, k)), abs=3e-4)
        for relation, key, tol in ((metrics.PoseRelation.translation_part, "translation_rmse_m", 3e-4),
                                   (metrics.PoseRelation.rotation_angle_deg, "rotation_rmse_deg", 1e-3)):
            r = metrics.RPE(relation, delta=100.0, delta_unit=Unit.meters, all_pairs=False, pairs_from_reference=True)
            r.process_data((ref, est))
            assert len(r.error) == ours["rpe"]["pairs"] >= 2
            assert ours["rpe"][key] == pytest.approx(r.get_statistic(metrics.StatisticsType.rmse), abs=tol)
    # The drift reduction is over the route: the ratio of the two APE RMSEs (the final-sample ratio beside it).
    t = s["trajectory"]
    assert s["drift_reduction"] == pytest.approx(t["odometry"]["ape_m"]["rmse"] / t["estimate"]["ape_m"]["rmse"])
    assert s["drift_reduction_final"] == pytest.approx(s["baseline_odometry"]["position_m"]["final"]
                                                       / s["errors"]["position_m"]["final"])
