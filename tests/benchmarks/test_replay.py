"""Fusion logs (`cvloop run --fusion-log`) and their replay through filter variants (`cvloop replay`)."""

import json

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.replay import FusionRecorder, compare, load_log, log_names, parse_variant, replay, table, turn_entries
from interfaces import Pose
from sim.fusion import FilterParams, ParticleFilter
from tests.benchmarks.test_run import SMALL
from tests.sim.test_fusion import _drive, _l_route, _line_map


class Observed:
    """A fusion driven as the loop core drives it: each call also reaches the observer, as LoopCore's do."""

    def __init__(self, fusion, observer) -> None:
        self.fusion, self.observer = fusion, observer

    def reset(self, pose, rng=None):
        self.fusion.reset(pose, rng)
        self.observer.on_reset(self.fusion)

    def predict(self, inc, dt_s):
        self.fusion.predict(inc, dt_s)
        self.observer.on_predict(inc, dt_s)

    def update(self, fix):
        self.fusion.update(fix)
        self.observer.on_update(fix)

    @property
    def pose(self):
        return self.fusion.pose


def _steps(poses):
    """Step records of a synthetic drive (what FusionRecorder.save reads of sim.loop.StepInfo)."""
    from types import SimpleNamespace

    return [SimpleNamespace(truth=Pose(np.array(p[:2], float), float(p[2])), distance_m=float(i))
            for i, p in enumerate(poses)]


def test_a_replay_from_the_recorded_start_reproduces_the_filter_and_a_variant_differs(tmp_path):
    """A synthetic drive with line maps (0 / 1, exact in float16): replayed from the recorded filter state
    with the same parameters, every estimate is the run's; with other parameters, it is not."""
    from sim.odometry import PRESETS

    poses = _l_route()

    def binary_line_map(truth_xy, yaw, rng):
        fix = _line_map(truth_xy, yaw, rng)
        return type(fix)(fix.xy, fix.yaw_rad, 0.7, (fix.prob > 0.2 * fix.prob.max()).astype(np.float32),
                         tile_geo=fix.tile_geo,
                         map_sigma_m=0.6 if rng.random() < 0.5 else None)  # half of them state their map's smoothing

    rec = FusionRecorder()
    run = _drive(Observed(ParticleFilter(PRESETS["consumer"]), rec), poses, make_fix=binary_line_map, seed=3)
    rec.save(tmp_path / "log.npz", _steps(poses), PRESETS["consumer"], {"what": "test"})
    log = load_log(tmp_path / "log.npz")
    assert len(log.inc) == len(poses) - 1 and len(log.fix_at) == len(rec.fixes) > 20
    # _drive reads the estimate after a step's fix, the loop (and the replay) before the next step's:
    # they differ on the steps that end with a fix and nowhere else.
    same = ~np.isin(np.arange(len(run)) + 1, log.fix_at)
    again = replay(log, FilterParams(), seed=None)
    assert np.array_equal(again[same], run[same])
    other = replay(log, FilterParams(joint=False), seed=None)
    assert not np.array_equal(other[same], run[same])
    # Each fix's own smoothing is in the log (NaN where it stated none) and the replay above used it.
    assert np.isnan(log.fix_map_sigma).sum() == len(log.fix_at) - (log.fix_map_sigma == 0.6).sum() > 5
    assert not np.array_equal(replay(log, FilterParams(fix_map_sigma=False), seed=None)[same], run[same])
    fresh = replay(log, FilterParams(), seed=11)  # another start: close, not equal
    assert not np.array_equal(fresh[same], run[same]) and np.median(np.abs(fresh[:, 1])) < 0.5


def test_cvloop_run_records_a_fusion_log_that_cvloop_replay_replays(tmp_path, capsys):
    out, log = tmp_path / "run", tmp_path / "logs" / "oracle.npz"
    assert main(["run", "--world", SMALL, "--route-m", "200", "--localizer", "oracle", "--fusion", "filter", "--quiet",
                 "--out", str(out), "--fusion-log", str(log)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    lg = load_log(log)
    assert len(lg.fix_at) == summary["fixes"]["accepted"] > 10 and lg.fix_has_map.all()
    assert len(lg.inc) == len(lg.truth) - 1 and lg.meta["localizer"] == "oracle" and lg.meta["complete"]
    # The run's filter is in the log (the default scenario's fixes are told +-1 deg: headings not weighed).
    assert lg.params == FilterParams(weigh_heading=False)
    # The oracle's one-hot maps are exact in float16: from the recorded start, the replay is the run.
    errs = replay(lg, seed=None)
    series = np.loadtxt(out / "series.csv", delimiter=",", skiprows=1, usecols=(2, 3, 4))
    assert np.allclose(errs, series[1:len(errs) + 1], atol=1e-3)
    capsys.readouterr()
    assert main(["replay", str(log), "--variant", "joint=false,yaw_sigma_deg=3", "--seeds", "2",
                 "--out", str(tmp_path / "rows.json")]) == 0
    printed = capsys.readouterr().out
    rows = json.loads((tmp_path / "rows.json").read_text())["rows"]
    assert [r["variant"] for r in rows] == ["default", "joint=false,yaw_sigma_deg=3"]
    assert "| oracle | default |" in printed and "turns: entry" in printed
    assert rows[0]["position_median_m"] < 0.5


@pytest.mark.parametrize("text, match", [("joint=maybe", "not a bool"), ("nope=1", "not FIELD=VALUE"),
                                         ("floor", "not FIELD=VALUE"), ("n_particles=1.5", "not a int")])
def test_a_bad_variant_is_a_clear_error(text, match):
    from errors import CvloopError

    with pytest.raises(CvloopError, match=match):
        parse_variant(text)


def test_replay_of_a_file_that_is_no_log_exits_2(tmp_path, capsys):
    bad = tmp_path / "x.npz"
    np.savez(bad, a=np.zeros(2))
    assert main(["replay", str(bad)]) == 2
    assert main(["replay", str(tmp_path / "missing.npz")]) == 2
    err = capsys.readouterr().err
    assert "is not a fusion log" in err and "fusion log not found" in err


def test_a_variant_parses_into_filter_params():
    p = parse_variant("joint=false, yaw_sigma_deg=3,n_particles=200")
    assert p == {"joint": False, "yaw_sigma_deg": 3.0, "n_particles": 200}
    assert isinstance(p["yaw_sigma_deg"], float) and isinstance(p["n_particles"], int)


def test_turn_entries_are_where_the_truth_starts_to_turn():
    poses = _l_route()  # 150 m east, a left turn of radius 15 m from x = 150 m, 150 m north
    (k,) = turn_entries(poses)
    assert 150.0 <= poses[k, 0] <= 151.5 and poses[k, 1] < 0.1  # 5 deg into the arc is 1.3 m
    assert len(turn_entries(poses[:140])) == 0  # the straight approach alone (1 m a pose)
    bend = poses.copy()
    bend[:, 2] = np.where(bend[:, 2] > np.radians(30), np.radians(30), bend[:, 2])  # a 30 deg bend: no turn
    assert len(turn_entries(bend)) == 0
    back = np.concatenate([poses, poses[::-1] + [0.0, 0.0, np.pi]])  # the L there and back, 1 m a pose
    left, u_turn, right = turn_entries(back)  # and the U-turn at its end
    assert left == k and u_turn == len(poses) - 1
    assert np.hypot(*(back[right, :2] - [165.0, 15.0])) < 1.5  # the arc's end, where the way back turns


def test_the_replay_rows_read_the_turns_and_pool_the_logs(tmp_path):
    """Two logs of the L route (one turn each): each row has its turn's entry error and the error after it,
    the pooled row has both turns, and the table prints them."""
    from sim.odometry import PRESETS

    poses = _l_route()
    logs = {}
    for seed in (1, 2):
        rec = FusionRecorder()
        _drive(Observed(ParticleFilter(PRESETS["consumer"], FilterParams(n_particles=300)), rec), poses, seed=seed)
        rec.save(tmp_path / f"l{seed}.npz", _steps(poses), PRESETS["consumer"], {})
        logs[f"l{seed}"] = load_log(tmp_path / f"l{seed}.npz")
    out = compare(logs, {"default": {}}, seeds=1)
    assert [r["log"] for r in out] == ["l1", "l2", "all"]
    k = turn_entries(poses)[0]
    for r, name in zip(out, logs):  # compare's one seed is filter seed 0: the same replay, read by hand
        again = replay(logs[name], seed=0)  # row j: the error at truth row j + 1
        assert r["turns"] == 1
        assert r["turn_entry_longitudinal_p90_m"] == pytest.approx(abs(again[k - 1, 0]))
        assert r["turn_entries_over_edge"] == float(abs(again[k - 1, 0]) > 0.6)
        d = logs[name].distance_m
        after = np.flatnonzero((d >= d[k] + 15.0) & (d < d[k] + 40.0))
        assert r["after_turn_lateral_p90_m"] == pytest.approx(np.abs(again[after - 1, 1]).max())
    assert out[2]["turns"] == 2
    assert out[2]["turn_entry_longitudinal_p90_m"] <= max(out[0]["turn_entry_longitudinal_p90_m"],
                                                          out[1]["turn_entry_longitudinal_p90_m"])
    printed = table(out, 1)
    assert "| all | default |" in printed and "(2) |" in printed


def test_logs_are_named_by_as_many_folders_as_tell_them_apart():
    from errors import CvloopError

    assert log_names(["runs/x/r0.npz", "runs/x/r1.npz"]) == ["r0", "r1"]
    assert log_names(["d/a/seed0/fusion.npz", "d/a/seed1/fusion.npz"]) == ["seed0/fusion", "seed1/fusion"]
    assert log_names(["d/a/seed0/fusion.npz", "d/b/seed0/fusion.npz"]) == ["a/seed0/fusion", "b/seed0/fusion"]
    with pytest.raises(CvloopError, match="named twice"):
        log_names(["d/r0.npz", "./d/r0.npz"])
