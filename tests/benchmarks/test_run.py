"""`cvloop run`, its files and recording, incomplete runs, bad input."""

import json
import math

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.rrlog import read_scalars
from benchmarks.run import run_episode
from localizer.base import Fix, Privileged, Query
from tests.worlds import SMALL, small


class LeftOfTruth(Privileged):
    """A localizer that answers the truth moved 2 m to the vehicle's left, fully confident."""

    name = "left-of-truth"

    def localize_with_truth(self, q: Query, truth) -> Fix:
        xy, yaw = truth.xy, truth.yaw_rad
        return Fix(np.asarray(xy) + 2.0 * np.array([-math.sin(yaw), math.cos(yaw)]), yaw, 1.0)


def test_a_pure_lateral_offset_is_lateral_in_the_summary(tmp_path):
    sc = small(route={"length_m": 300.0}, odometry={"preset": "perfect"},
               localization={"every_m": 3.0, "fusion": "replace"})
    s = run_episode(sc, LeftOfTruth(), seed=2, out=tmp_path, progress=False)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["errors"]["lateral_m"]["median"] == pytest.approx(2.0, abs=0.1)
    assert saved["errors"]["longitudinal_m"]["median"] < 0.2
    assert saved["complete"] is True and saved["fixes"]["accepted"] == saved["fixes"]["attempted"] > 10
    assert s["errors"] == saved["errors"]
    # The single fixes' own errors: 2 m left, on the steps that had a fix, beside the fused estimate's.
    assert saved["single_fix"]["lateral_m"]["median"] == pytest.approx(2.0, abs=1e-3)
    assert saved["single_fix"]["longitudinal_m"]["max"] < 1e-3
    import csv

    with (tmp_path / "series.csv").open() as fh:
        series = list(csv.DictReader(fh))
    fixed = [r for r in series if r["fix_lateral_m"]]
    assert len(fixed) == saved["fixes"]["attempted"]
    assert all(r["fix_applied"] == "1" for r in fixed) and all(float(r["fix_lateral_m"]) > 1.99 for r in fixed)
    assert "single fixes" in (tmp_path / "report.md").read_text()


class LeftOfTruthRecorded(LeftOfTruth):
    """LeftOfTruth that keeps each query's truth position."""

    def __init__(self):
        self.truths = []

    def localize_with_truth(self, q: Query, truth) -> Fix:
        self.truths.append(np.array(truth.xy, float))
        return super().localize_with_truth(q, truth)


def test_the_single_fixes_are_split_by_whether_their_truth_lay_near_a_turn(tmp_path):
    """``single_fix_near_turns`` / ``single_fix_elsewhere``: the fixes whose truth lay within
    ``localization.turn_within_m`` of a turn of the route (recomputed here from the route the summary names), and
    the rest; together the single fixes; each with the fixes' own errors."""
    from sim.control import route_lane_pieces, route_turn_points
    from sim.scene import world
    from sim.traffic import route_from_edges

    sc = small(route={"length_m": 400.0}, odometry={"preset": "perfect"}, traffic={"density_per_lane_km": 0.0},
               localization={"every_m": 3.0, "fusion": "replace", "turn_within_m": 12.0})
    loc = LeftOfTruthRecorded()
    run_episode(sc, loc, seed=4, out=tmp_path, progress=False)
    saved = json.loads((tmp_path / "summary.json").read_text())
    net = world(SMALL).network
    route = route_from_edges(net, saved["provenance"]["route"]["edges"])
    pieces, internal, _ = route_lane_pieces(net, route)
    turns = route_turn_points(pieces, internal, sc.localization.turn_min_deg)
    near = [bool(np.min(np.linalg.norm(turns - xy, axis=1)) <= 12.0) for xy in loc.truths]
    got_near, got_else = saved["single_fix_near_turns"], saved["single_fix_elsewhere"]
    assert got_near["fixes"] == sum(near) > 3 and got_else["fixes"] == len(near) - sum(near) > 3
    assert got_near["fixes"] + got_else["fixes"] == saved["fixes"]["attempted"]
    for part in (got_near, got_else):
        assert part["lateral_m"]["median"] == pytest.approx(2.0, abs=1e-3)
    report = (tmp_path / "report.md").read_text()
    assert f"single fixes near turns ({sum(near)})" in report and "single fixes elsewhere" in report
    # series.csv marks each fix alike, and benchmarks.fixes pools them by that mark.
    import csv

    from benchmarks.fixes import pooled

    with (tmp_path / "series.csv").open() as fh:
        marks = [r["fix_near_turn"] for r in csv.DictReader(fh) if r["fix_lateral_m"]]
    assert marks == ["1" if x else "0" for x in near]
    rows = {r["part"]: r for r in pooled([tmp_path])}
    assert (rows["near turns"]["fixes"], rows["elsewhere"]["fixes"]) == (sum(near), len(near) - sum(near))
    assert rows["near turns"]["lateral_over_1_pct"] == 100.0 and rows["near turns"]["heading_over_0.5_pct"] == 0.0
    assert rows["elsewhere"]["lateral_p95_m"] == pytest.approx(2.0, abs=1e-3)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    code = main(["run", "--world", SMALL, "--route-m", "300", "--localizer", "oracle", "--quiet", "--out", str(out)])
    assert code == 0
    return out


def test_run_writes_the_contract_files(run_dir):
    for name in ("summary.json", "run.rrd", "report.md", "errors.png", "groundtruth.tum", "estimate.tum"):
        assert (run_dir / name).stat().st_size > 0, name
    s = json.loads((run_dir / "summary.json").read_text())
    for key in ("scenario", "localizer", "seed", "distance_m", "duration_s", "fixes", "errors", "baseline_odometry",
                "drift_reduction", "timing"):
        assert key in s
    for block in ("errors", "baseline_odometry"):
        for err in ("lateral_m", "longitudinal_m", "heading_deg", "position_m"):
            assert set(s[block][err]) == {"mean", "median", "p95", "max", "final"}
    assert s["errors"]["position_m"]["median"] < 1.0 < s["baseline_odometry"]["position_m"]["final"]
    assert s["drift_reduction"] > 1.0
    tum = (run_dir / "groundtruth.tum").read_text().splitlines()
    assert len(tum[0].split()) == 8
    assert "![errors over distance](errors.png)" in (run_dir / "report.md").read_text()


def test_recording_holds_one_value_per_step_of_each_series(run_dir):
    series = read_scalars(run_dir / "run.rrd")
    n_steps = len((run_dir / "groundtruth.tum").read_text().splitlines()) - 1  # rows include the reset
    for group in ("errors", "baseline_odometry"):
        for name in ("lateral_m", "longitudinal_m", "heading_deg"):
            s = series[f"/{group}/{name}"]
            steps = [st for st, _ in s]
            assert steps == list(range(1, n_steps + 1))
    final = json.loads((run_dir / "summary.json").read_text())["errors"]["lateral_m"]["final"]
    assert abs(series["/errors/lateral_m"][-1][1]) == pytest.approx(final, abs=1e-6)


def test_sumo_failing_mid_run_leaves_an_incomplete_summary(tmp_path, monkeypatch, capsys):
    from errors import SimulationError
    from sim.traffic import TrafficSim

    real_step = TrafficSim.step
    calls = {"n": 0}

    def failing(self):
        calls["n"] += 1
        if calls["n"] > 60:
            raise SimulationError("SUMO failed at t=6.0 s: injected")
        return real_step(self)

    monkeypatch.setattr(TrafficSim, "step", failing)
    code = main(
        ["run", "--world", SMALL, "--route-m", "300", "--localizer", "odometry", "--quiet", "--out", str(tmp_path)]
    )
    assert code == 2
    assert "injected" in capsys.readouterr().err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["complete"] is False and "injected" in s["error"]
    assert s["distance_m"] > 0 and (tmp_path / "run.rrd").stat().st_size > 0


def test_interrupted_run_flushes_what_it_has(tmp_path, monkeypatch):
    from sim.traffic import TrafficSim

    real_step = TrafficSim.step
    calls = {"n": 0}

    def interrupted(self):
        calls["n"] += 1
        if calls["n"] > 40:
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(TrafficSim, "step", interrupted)
    code = main(
        ["run", "--world", SMALL, "--route-m", "300", "--localizer", "odometry", "--quiet", "--out", str(tmp_path)]
    )
    assert code == 130
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["complete"] is False and s["error"] == "interrupted"


@pytest.mark.parametrize(
    "args,match",
    [
        (["--localizer", "telepathy"], "unknown localizer"),
        (["--scenario", "nosuch"], "unknown scenario"),
    ],
)
def test_run_bad_input(args, match, tmp_path, capsys):
    code = main(["run", "--world", SMALL, "--quiet", "--out", str(tmp_path), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and match in err and len(err.splitlines()) == 1


def test_run_corrupt_scenario_and_unwritable_output(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'world = "grid"\n[route\x00\xff')
    assert main(["run", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.toml" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["run", "--world", SMALL, "--out", str(blocker / "o")]) == 2
    assert "cannot write to output folder" in capsys.readouterr().err


class RecordsRanges(LeftOfTruth):
    """LeftOfTruth that keeps the heading range each query states."""

    def __init__(self):
        self.ranges = []

    def localize_with_truth(self, q: Query, truth) -> Fix:
        self.ranges.append(q.rotation_range_deg)
        return super().localize_with_truth(q, truth)


@pytest.mark.parametrize("fusion, stated", [("filter", 2.0), ("replace", 20.0)])
def test_each_fix_is_told_the_heading_range_of_the_fusion_that_holds_the_prior(fusion, stated):
    loc = RecordsRanges()
    sc = small(route={"length_m": 60.0}, localization={"fusion": fusion},
               prior={"rotation_noise_deg": 20.0, "filter_rotation_noise_deg": 2.0})
    run_episode(sc, loc, seed=1, out=None, progress=False)
    assert loc.ranges and set(loc.ranges) == {stated}


def test_an_episode_on_the_process_s_kept_scene_equals_one_on_a_fresh_build():
    from sim import scene
    from sim.spec import parse_world_spec

    sc = small(route={"length_m": 120.0}, localization={"fusion": "filter"})
    scene.release()
    fresh = run_episode(sc, "classical", seed=1, out=None, progress=False)
    kept = scene.scene(sc.world, sc.sensors.camera, sc.ground, sc.satellite)
    # Another episode on the same scene renders and localizes on it first, then the first again.
    run_episode(sc, "classical", seed=4, out=None, progress=False)
    assert all(a is b for a, b in zip(scene.scene(sc.world, sc.sensors.camera, sc.ground, sc.satellite), kept))
    again = run_episode(sc, "classical", seed=1, out=None, progress=False)
    assert again["fixes"]["accepted"] == fresh["fixes"]["accepted"] > 5
    assert again["errors"] == fresh["errors"]
    # A different scene replaces the kept one.
    other = sc.with_world("grid:seed=6,blocks=2,block_m=100").replace(route={"length_m": 50.0})
    run_episode(other, "odometry", seed=1, out=None, progress=False)
    assert scene.kept_spec() == str(parse_world_spec(other.world)) and scene.world(other.world) is not kept[0]


def test_a_stored_route_is_driven_and_with_its_seed_is_the_run_again(run_dir, tmp_path, capsys):
    first = json.loads((run_dir / "summary.json").read_text())
    edges = first["provenance"]["route"]["edges"]
    again = tmp_path / "again"
    assert main(["run", "--world", SMALL, "--route-m", "300", "--localizer", "oracle", "--quiet",
                 "--route", str(run_dir / "summary.json"), "--out", str(again)]) == 0
    second = json.loads((again / "summary.json").read_text())
    assert second["provenance"]["route"]["edges"] == edges
    assert second["errors"] == first["errors"] and second["distance_m"] == first["distance_m"]
    (tmp_path / "r.json").write_text(json.dumps(edges[:1] + ["no-such-edge"]))
    assert main(["run", "--world", SMALL, "--quiet", "--route", str(tmp_path / "r.json"), "--out",
                 str(tmp_path / "bad")]) == 2
    assert "'no-such-edge' is not in this network" in capsys.readouterr().err


@pytest.mark.parametrize("sig", ["SIGTERM", pytest.param("SIGHUP", marks=pytest.mark.slow)])  # the same path
def test_a_terminated_run_writes_what_it_measured_and_exits_with_the_signal(tmp_path, sig):
    """kill (SIGTERM) or a closed terminal (SIGHUP) ends a run as SIGINT does: summary, series and report are
    written, marked incomplete, and the exit code is 128 + the signal."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "benchmarks.cli", "run", "--world", SMALL, "--route-m", "2000",
                             "--localizer", "classical", "--quiet", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "run.rrd").exists() and time.monotonic() < deadline:  # the episode has begun
        time.sleep(0.2)
    time.sleep(3.0)
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + getattr(signal, sig), err
    assert f"stopped by {sig}" in err and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["error"] == f"stopped by signal {int(getattr(signal, sig))}"
    assert s["distance_m"] > 0 and (out / "series.csv").stat().st_size > 100 and (out / "report.md").exists()
