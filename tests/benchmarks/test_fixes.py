"""benchmarks.fixes: the fixes of a run or drift folder's episodes pooled, near turns and elsewhere."""

import json

import pytest

from benchmarks.fixes import main, pooled
from errors import CvloopError

HEADER = ("time_s,distance_m,longitudinal_m,lateral_m,heading_deg,position_m,odometry_longitudinal_m,"
          "odometry_lateral_m,odometry_heading_deg,fix_applied,fix_longitudinal_m,fix_lateral_m,fix_heading_deg,"
          "lane_offset_m")


def _episode(path, localizer, fixes, marked=True):
    """An episode folder: fixes = [(lateral, longitudinal, heading, near)], one step without a fix first."""
    path.mkdir(parents=True)
    (path / "summary.json").write_text(json.dumps({"localizer": localizer}))
    lines = [HEADER + (",fix_near_turn" if marked else ""), "0.1," + "0," * 8 + ",,,,," + ("," if marked else "")]
    for lat, lon, head, near in fixes:
        lines.append("0.2," + "0," * 8 + f"1,{lon},{lat},{head},0.1" + (f",{int(near)}" if marked else ""))
    (path / "series.csv").write_text("\n".join(lines) + "\n")


def test_fixes_are_pooled_per_localizer_over_episodes_and_split_by_their_mark(tmp_path, capsys):
    _episode(tmp_path / "a" / "seed0", "A", [(0.2, 5.0, 0.3, True), (1.5, -0.5, -2.0, True), (-0.7, 0.1, 0.6, False)])
    _episode(tmp_path / "a" / "seed1", "A", [(0.1, 0.1, 0.1, False)])
    _episode(tmp_path / "a" / "other", "B", [(3.0, 3.0, 3.0, False)])
    rows = {(r["localizer"], r["part"]): r for r in pooled([tmp_path / "a"])}
    assert set(rows) == {("A", "near turns"), ("A", "elsewhere"), ("B", "elsewhere")}
    near, far = rows[("A", "near turns")], rows[("A", "elsewhere")]
    assert (near["fixes"], far["fixes"], near["episodes"]) == (2, 2, 2)
    assert near["lateral_over_1_pct"] == 50.0 and near["longitudinal_over_1_pct"] == 50.0
    assert near["heading_over_1_pct"] == 50.0 and far["lateral_over_0.5_pct"] == 50.0
    assert far["heading_over_0.5_pct"] == 50.0 and far["heading_over_1_pct"] == 0.0
    assert main([str(tmp_path / "a")]) == 0
    assert "| A | near turns | 2 (2) | 50.0 / 50.0 % |" in capsys.readouterr().out


def test_a_folder_without_episodes_or_marks_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty")]) == 2
    assert "no episode" in capsys.readouterr().err
    _episode(tmp_path / "old" / "seed0", "A", [(0.2, 5.0, 0.3, True)], marked=False)
    with pytest.raises(CvloopError, match="no fix_near_turn column"):
        pooled([tmp_path / "old"])
