"""The single-query protocol: stored splits, offsets in the true vehicle frame, metrics."""

import json

import numpy as np
import pytest

import frames
from benchmarks.cli import main
from benchmarks.eval import evaluate, paper_table
from errors import CvloopError
from localizer.query_splits import SPLIT_WORLDS, load_split, make_split, save_split
from sim.spec import parse_world_spec
from tests.worlds import SMALL


@pytest.fixture(scope="module")
def split_file(tmp_path_factory):
    q = make_split("test2", 8, seed=4, worlds=[SMALL])
    return save_split(tmp_path_factory.mktemp("split") / "tiny.json", "test2", q, "make_split(test2, 8, seed=4)", 4,
                      20.0, 10.0)


def test_split_is_deterministic_and_offsets_are_in_the_vehicle_frame(split_file):
    a = make_split("test2", 8, seed=4, worlds=[SMALL])
    b = make_split("test2", 8, seed=5, worlds=[SMALL])
    doc = load_split(str(split_file))
    assert doc["queries"] == a and a != b
    for q in a:
        assert abs(q.d_lat_m) <= 20 and abs(q.d_lon_m) <= 20 and abs(q.d_yaw_deg) <= 10
        (txy, tyaw), (pxy, pyaw) = q.truth, q.prior
        lon, lat, head = frames.pose_errors(pxy, pyaw, txy, tyaw)
        assert lon == pytest.approx(q.d_lon_m) and lat == pytest.approx(q.d_lat_m)
        assert head == pytest.approx(q.d_yaw_deg)


def _off_centre_m(world, xy) -> float:
    """Distance of a point from the nearest lane centreline (densely resampled)."""
    from sim import geometry2d as g2

    pts = np.concatenate([g2.resample(lane.shape, 0.05)[0] for e in world.network.edges.values() for lane in e.lanes])
    return float(np.min(np.linalg.norm(pts - xy, axis=1)))


def test_training_truths_can_spread_over_the_whole_lane_while_test_truths_keep_it():
    from localizer.data import PairGenerator
    from localizer.model import SeedConfig
    from localizer.query_splits import sample_poses
    from localizer.train import TrainConfig
    from sim.world import build_world

    w = build_world(SMALL)
    keep = [_off_centre_m(w, np.array(p[:2])) for p in sample_poses(w, 60, np.random.default_rng(0))]
    wide = [_off_centre_m(w, np.array(p[:2])) for p in sample_poses(w, 60, np.random.default_rng(0), lateral_m=1.6)]
    assert max(keep) <= 0.5 + 0.05 and max(wide) <= 1.6 + 0.05
    assert np.mean(np.array(wide) > 0.6) > 0.4  # uniform over +-1.6 m: 5/8 of them beyond 0.6 m
    assert PairGenerator(SeedConfig(), [SMALL], lateral_m=1.6).lateral_m == 1.6
    assert TrainConfig().truth_lateral_m == 0.5  # the default is the splits' (training as before)
    with pytest.raises(CvloopError, match="truth_lateral_m"):
        TrainConfig(truth_lateral_m=-1.0)


def _from_junction_m(world, xy) -> float:
    """Distance of a point from the nearest junction polygon (0 inside one)."""
    import cv2

    best = np.inf
    for j in world.network.junctions:
        if len(j.shape) >= 3:
            d = cv2.pointPolygonTest(np.asarray(j.shape, np.float32).reshape(-1, 1, 2), tuple(map(float, xy)), True)
            best = min(best, max(0.0, -d))
    return float(best)


def test_training_truths_can_be_drawn_near_junctions_while_the_default_draw_is_unchanged():
    from localizer.query_splits import sample_poses
    from localizer.train import TrainConfig
    from sim.world import build_world

    w = build_world(SMALL)
    plain = sample_poses(w, 40, np.random.default_rng(3))
    again = sample_poses(w, 40, np.random.default_rng(3), junction_share=0.0, junction_m=5.0)
    assert plain == again  # share 0: the same draw from the same generator (the stored splits stay valid)
    far = [_from_junction_m(w, np.array(p[:2])) for p in plain]
    near = [_from_junction_m(w, np.array(p[:2])) for p in sample_poses(w, 40, np.random.default_rng(3),
                                                                       junction_share=1.0, junction_m=10.0)]
    assert min(far) > 6.0  # 10-90 % along lanes of ~80 m: never the last / first 8 m before / after a junction
    assert max(near) <= 10.0 + 0.6  # within 10 m of a lane's end or start (+ the 0.5 m lateral spread), or inside
    assert np.mean(np.array(near) < 6.0) > 0.5 and min(near) == 0.0  # interiors and the metres next to them
    assert TrainConfig().near_junction_share == 0.0
    with pytest.raises(CvloopError, match="near_junction_share"):
        TrainConfig(near_junction_share=1.5)


def test_eval_can_move_the_truths_off_the_lane_centre_and_measures_the_pull_back(split_file, tmp_path):
    """A localizer that answers the lane centre the split put each truth near (the bias a model trained on
    centred cars learns) has a lateral bias of minus the offset; the truth moved, the prior offset kept."""
    from benchmarks.eval import evaluate_queries
    from localizer.base import Fix

    doc = load_split(str(split_file))
    seen = []

    from localizer.base import Privileged

    class LaneCentre(Privileged):
        name = "lane-centre"

        def localize_with_truth(self, q, truth):
            txy, tyaw = truth.xy, truth.yaw_rad
            seen.append((np.array(txy), np.array(q.prior_xy)))
            centre = np.asarray(txy) - frames.rot2(tyaw) @ np.array([0.0, 1.2])
            return Fix(centre, tyaw, 1.0, None)

    m = evaluate_queries(LaneCentre(), doc, doc["queries"], 20.0, 10.0, progress=False, truth_lateral_m=1.2)
    assert m["lateral_bias_m"] == pytest.approx(-1.2) and m["protocol"]["truth_lateral_m"] == 1.2
    assert m["lateral_m"]["within"]["1"] == 0.0 and m["longitudinal_m"]["median"] == pytest.approx(0.0, abs=1e-9)
    assert len(seen) == len(doc["queries"])
    for (txy, pxy), q in zip(seen, sorted(doc["queries"], key=lambda q: (q.world, q.time))):
        (t0, yaw), (p0, _) = q.truth, q.prior
        assert np.allclose(txy - t0, frames.rot2(yaw) @ np.array([0.0, 1.2]))  # 1.2 m to the truth's left
        assert np.allclose(pxy - txy, p0 - t0)  # the prior offset kept
    with pytest.raises(CvloopError, match="truth lateral offset"):
        evaluate_queries(LaneCentre(), doc, doc["queries"], 20.0, 10.0, progress=False, truth_lateral_m=9.0)
    # The command: a single evaluation writes the bias and the moved protocol.
    assert main(["eval", "--localizer", "oracle", "--split", str(split_file), "--truth-lateral-m", "-0.8",
                 "--quiet", "--out", str(tmp_path / "e")]) == 0
    got = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert got["protocol"]["truth_lateral_m"] == -0.8 and abs(got["lateral_bias_m"]) < 0.5  # the oracle follows


def test_stored_test_splits_name_their_command_and_seed():
    for split in ("test1", "test2"):
        doc = load_split(split)
        assert doc["n"] == len(doc["queries"]) == 1000
        assert doc["command"].startswith("python -m localizer.query_splits") and isinstance(doc["seed"], int)
        assert {q.world for q in doc["queries"]} <= {str(parse_world_spec(w)) for w in SPLIT_WORLDS[split]}
    # test2's worlds are never seen in training
    assert not set(SPLIT_WORLDS["test2"]) & set(SPLIT_WORLDS["train"])


def test_oracle_and_odometry_metrics(split_file):
    m = evaluate("oracle", str(split_file), progress=False)
    assert m["n"] == 8 and m["lateral_m"]["within"]["1"] == 100.0 and m["heading_deg"]["within"]["1"] == 100.0
    o = evaluate("odometry", str(split_file), progress=False)  # answers the prior: the offsets themselves
    doc = load_split(str(split_file))
    assert o["lateral_m"]["median"] == pytest.approx(np.median([abs(q.d_lat_m) for q in doc["queries"]]), abs=1e-6)
    table = paper_table([m, o])
    assert "oracle" in table and "test2 lat 1" in table


def test_eval_command_writes_metrics(split_file, tmp_path):
    assert main(["eval", "--localizer", "oracle", "--split", str(split_file), "--quiet", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("split", "world", "localizer", "n", "lateral_m", "longitudinal_m", "heading_deg", "position_m",
                "ms_per_query"):
        assert key in m
    assert set(m["lateral_m"]["within"]) == {"1", "3", "5"}


def test_bad_split():
    with pytest.raises(CvloopError, match="split file not found"):
        load_split("test9")
    with pytest.raises(CvloopError, match="unknown split"):
        make_split("validation", 3)


def test_eval_of_several_localizers_and_splits_writes_the_papers_table_and_resumes(split_file, tmp_path, monkeypatch):
    import benchmarks.eval as ev

    q1 = make_split("test1", 3, seed=6, worlds=[SMALL])
    t1 = save_split(tmp_path / "tiny1.json", "test1", q1, "make_split(test1, 3, seed=6)", 6, 20.0, 10.0)
    out = tmp_path / "many"
    args = ["eval", "--localizer", "oracle,odometry", "--split", f"{t1},{split_file}", "--n", "3", "--quiet",
            "--out", str(out)]
    assert main(args) == 0
    for loc in ("oracle", "odometry"):
        for stem, split in (("tiny1", "test1"), ("tiny", "test2")):
            m = json.loads((out / loc / stem / "metrics.json").read_text())
            assert m["localizer"] == loc and m["split"] == split and m["n"] == 3
    table = (out / "table.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in table.splitlines() if line.startswith("| ")}
    assert "test1 lat 1" in rows["localizer"] and "test2 head 5" in rows["localizer"]
    assert rows["oracle"].count("100.00") >= 12  # lateral and heading within 1 / 3 / 5 on both splits
    assert "76.44" in rows["seed (paper, KITTI)"] and "35.54" in rows["lm (paper, KITTI)"]
    assert "seed-gp (paper, KITTI)" not in rows  # the ablations only beside our own ablation rows
    # Run again: every pair is read back, none recomputed; another n recomputes.
    calls = []
    real = ev.evaluate
    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: calls.append(a) or real(*a, **k))
    assert main(args) == 0 and calls == []
    assert main(["eval", "--localizer", "odometry", "--split", f"{t1},{split_file}", "--n", "2", "--quiet", "--out",
                 str(out)]) == 0
    assert len(calls) == 2  # another n: each split again
    # A bad name anywhere in the list fails before the first evaluation.
    calls.clear()
    argv = ["eval", "--localizer", "oracle,nonesuch", "--split", str(split_file), "--quiet", "--out", str(out)]
    assert main(argv) == 2
    assert calls == []


def test_a_map_products_stored_results_are_keyed_by_its_members_checkpoints():
    from benchmarks.eval import _folder
    from benchmarks.provenance import localizer_id

    seed = localizer_id("seed")
    assert "@" in seed  # the shipped checkpoint's hash
    assert localizer_id("seed+classical") == f"{seed}+classical"
    assert _folder("runs/x/cand.pt+classical") == "checkpoint-cand+classical"


def test_a_stored_split_named_by_its_name_labels_its_metrics_and_table_column(split_file, monkeypatch):
    """A split file of split test2 stored under another name (test2-junction) is its own column, not test2's."""
    import shutil

    import localizer.query_splits
    from benchmarks.eval import evaluate

    shutil.copy(split_file, split_file.parent / "tiny-junction.json")
    monkeypatch.setattr(localizer.query_splits, "SPLIT_DIR", split_file.parent)
    named = evaluate("odometry", "tiny-junction", n=2, progress=False)
    by_path = evaluate("odometry", str(split_file), n=2, progress=False)
    assert named["split"] == "tiny-junction" and by_path["split"] == "test2"
    assert named["longitudinal_m"] == by_path["longitudinal_m"]  # the same queries
    table = paper_table([named], paper=True)
    assert "tiny-junction lat 1" in table and "(paper, KITTI)" not in table  # KITTI has no junction split


def test_the_val_split_shares_no_world_seed_or_capture_time_with_training_or_the_tests():
    from localizer.query_splits import SPLIT_TIMES

    def seeds(split):
        return {parse_world_spec(w).seed for w in SPLIT_WORLDS[split]}

    others = seeds("train") | seeds("test1") | seeds("test2")
    assert seeds("val") and not seeds("val") & others
    for split in ("train", "test1", "test2"):
        assert not set(map(str, SPLIT_TIMES["val"])) & set(map(str, SPLIT_TIMES[split]))
    doc = load_split("val")
    assert doc["split"] == "val" and doc["n"] == 300
    assert {q.world for q in doc["queries"]} == {str(parse_world_spec(w)) for w in SPLIT_WORLDS["val"]}


def test_the_training_worlds_are_dozens_and_keep_test2_s_kind_and_styles_out():
    from localizer.query_splits import SPLIT_WORLDS
    from sim.spec import parse_world_spec

    train = [parse_world_spec(w) for w in SPLIT_WORLDS["train"]]
    test2 = [parse_world_spec(w) for w in SPLIT_WORLDS["test2"]]
    assert len(train) >= 24 and len({str(w) for w in train}) == len(train)
    assert {w.kind.value for w in train} == {"grid", "spider", "random"}  # test2's highway is unseen
    assert not {w.seed for w in train} & {w.seed for w in test2}
    kinds_styles = {(w.kind.value, w.style.value) for w in train}
    assert ("spider", "urban") not in kinds_styles and ("random", "suburban") not in kinds_styles
    assert SPLIT_WORLDS["test1"] == SPLIT_WORLDS["train"][:4]  # test1: training worlds, other places and times


def test_the_one_way_val_split_is_one_way_roads_of_its_own_seeds_at_val_s_times():
    """localizer/splits/val-oneway.json: the command it names, on the val-oneway worlds (two random ones with every
    road one-way, then a grid with every inner street one-way), 100 queries each, of seeds no training, val or test2
    world has, at val's capture times."""
    from localizer.query_splits import SPLIT_TIMES

    doc = load_split("val-oneway")
    assert doc["split"] == "val-oneway" and doc["n"] == len(doc["queries"]) == 300
    assert doc["command"] == ("python -m localizer.query_splits --split val-oneway --n 300 "
                              "--out localizer/splits/val-oneway.json")
    worlds = [parse_world_spec(w) for w in SPLIT_WORLDS["val-oneway"]]
    assert [q.world for q in doc["queries"]] == [str(w) for w in worlds for _ in range(100)]
    assert [w.kind.value for w in worlds] == ["random", "random", "grid"] and all(w.get("bidi") == 0.0 for w in worlds)
    others = {parse_world_spec(w).seed for s in ("train", "val", "test2") for w in SPLIT_WORLDS[s]}
    assert not {w.seed for w in worlds} & others
    assert SPLIT_TIMES["val-oneway"] == SPLIT_TIMES["val"]
    assert doc["times"] == [list(map(list, t)) for t in SPLIT_TIMES["val"]]


def test_the_lanes_val_split_is_roads_of_three_and_four_lanes_of_its_own_seeds_at_val_s_times():
    """localizer/splits/val-lanes.json: the command it names, on the val-lanes worlds (a random world one-way, a
    spider two-way, a grid of one-way inner streets, every road of three or four lanes a direction), 100 queries
    each, of seeds no training, val, val-oneway or test2 world has, at val's capture times; training refuses them."""
    from localizer.query_splits import HELD_OUT_SPLITS, SPLIT_TIMES

    doc = load_split("val-lanes")
    assert doc["split"] == "val-lanes" and doc["n"] == len(doc["queries"]) == 300
    assert doc["command"] == ("python -m localizer.query_splits --split val-lanes --n 300 "
                              "--out localizer/splits/val-lanes.json")
    worlds = [parse_world_spec(w) for w in SPLIT_WORLDS["val-lanes"]]
    assert [q.world for q in doc["queries"]] == [str(w) for w in worlds for _ in range(100)]
    assert [w.kind.value for w in worlds] == ["random", "spider", "grid"] and all(w.get("lanes") >= 3 for w in worlds)
    assert [w.get("bidi") for w in worlds if w.kind.value != "spider"] == [0.0, 0.0]
    others = {parse_world_spec(w).seed for s in ("train", "val", "val-oneway", "test2") for w in SPLIT_WORLDS[s]}
    assert not {w.seed for w in worlds} & others
    assert "val-lanes" in HELD_OUT_SPLITS and doc["times"] == [list(map(list, t)) for t in SPLIT_TIMES["val"]]
