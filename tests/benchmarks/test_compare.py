"""`cvloop compare`: a leaderboard over run and drift folders, means and intervals over episodes."""

import json

import pytest

from benchmarks.cli import main
from benchmarks.compare import driving_score, interval, t975


def test_the_interval_is_students_t_over_the_episodes():
    mean, half = interval([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(4.303 * 1.0 / 3 ** 0.5)
    assert interval([5.0]) == (5.0, None)
    assert t975(100) == 1.96


def test_the_driving_score_is_completion_times_the_penalties():
    s = {"distance_m": 500.0, "provenance": {"route": {"length_m": 1000.0}},
         "control": {"collisions": 1, "lane_departures": 2, "off_road": False}}
    assert driving_score(s) == pytest.approx(0.5 * 0.60 * 0.80 ** 2)
    s["control"]["off_road"] = True
    assert driving_score(s) == pytest.approx(0.5 * 0.60 * 0.80 ** 2 * 0.50)


def test_compare_reads_drift_and_run_folders_into_one_table(tmp_path, capsys, small_scenario):
    drift = tmp_path / "drift"
    assert main(["drift", "--scenarios", small_scenario, "--odometry", "consumer", "--localizers", "odometry,oracle",
                 "--fusion", "filter", "--route-m", "120", "--seeds", "2", "--control", "closed", "--no-rrd",
                 "--quiet", "--out", str(drift)]) == 0
    out = tmp_path / "cmp"
    assert main(["compare", str(drift), "--out", str(out)]) == 0
    doc = json.loads((out / "compare.json").read_text())
    rows = {r["localizer"]: r for r in doc["rows"]}
    assert set(rows) == {"odometry", "oracle"} and all(r["episodes"] == 2 for r in rows.values())
    odo, ora = rows["odometry"]["metrics"], rows["oracle"]["metrics"]
    assert ora["ape_rmse_m"]["mean"] < odo["ape_rmse_m"]["mean"] and ora["ape_rmse_m"]["ci95"] is not None
    assert 0.0 <= ora["driving_score"]["mean"] <= 1.0 and ora["route_completion"]["mean"] > 0.9
    assert "driving score" in (out / "compare.md").read_text() and (out / "compare.png").stat().st_size > 5000
    assert main(["compare", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "not a folder" in capsys.readouterr().err
