"""Road networks from the three sources (netgenerate, highway-env, OSM), their cache and their errors (sim.network)."""

import gzip
import time
from pathlib import Path

import numpy as np
import pytest

from errors import NetworkBuildError, WorldSpecError
from sim.network import build_net_file, load_network
from sim.spec import parse_world_spec
from sim.world import SolidKind, build_world
from tests.osm_fixtures import write_small_town


def build_net_in_cache(t: dict) -> dict:  # top level: fan_out's worker processes import it
    import os

    os.environ["CVLOOP_CACHE"] = t["cache"]
    time.sleep(max(0.0, t["start_at"] - time.time()))  # both workers start building at the same moment
    return {"net": str(build_net_file(parse_world_spec(t["spec"])))}


def test_worker_processes_building_the_same_network_at_once_share_it(tmp_path):
    """A fresh cache, two drift workers on one scenario: each builds under its own temporary name and
    moves it into place. Before, both wrote one temporary file; where one's move fell between the
    other's write and move, the other's failed (a 4-scenario drift run lost its second default row)."""
    from benchmarks.fanout import fan_out

    spec = "grid:seed=7,blocks=3,block_m=90"
    start_at = time.time() + 6.0  # after both spawned workers have imported what they need
    tasks = [{"cache": str(tmp_path / "cache"), "spec": spec, "start_at": start_at} for _ in range(2)]
    nets = {r["net"] for r in fan_out(build_net_in_cache, tasks, workers=2, progress=False)}
    assert len(nets) == 1
    net = Path(nets.pop())
    assert len(load_network(net).edges) > 10
    assert [p.name for p in net.parent.iterdir()] == ["net.net.xml"]  # no temporary left behind


@pytest.mark.parametrize("spec", ["spider:seed=2,arms=5,circles=2,radius_m=60", "random:seed=3,iterations=15"])
def test_netgenerate_kinds_build(spec):
    w = build_world(spec)
    assert len(w.network.edges) > 5 and w.stats["buildings"] > 0


def test_perturbed_grid_blocks_are_not_square():
    w = build_world("grid:seed=1,blocks=2,block_m=100,perturb_m=8")
    lengths = sorted(e.length_m for e in w.network.edges.values())
    assert lengths[-1] - lengths[0] > 2.0


@pytest.mark.parametrize("layout", ["highway", "merge", "roundabout", "intersection"])
def test_highway_env_layouts_convert(layout):
    w = build_world(f"highway:layout={layout},length_m=400")
    assert len(w.network.edges) >= 1
    assert w.network.total_length_m > 100


def test_highway_env_lanes_keep_right_hand_traffic():
    """highway-env's lane 1 lies below lane 0 on screen (y down) = to the right when mirrored into W."""
    w = build_world("highway:layout=highway,length_m=300")
    (edge,) = w.network.edges.values()
    lanes = sorted(edge.lanes, key=lambda lane: lane.index)
    assert len(lanes) == 4
    # SUMO lane 0 is the rightmost; driving east (+x), right is south (-y).
    ys = [lane.shape[:, 1].mean() for lane in lanes]
    assert ys == sorted(ys)
    assert edge.lanes[0].shape[-1, 0] > edge.lanes[0].shape[0, 0]


def test_osm_import_of_a_small_file(tmp_path):
    osm = write_small_town(tmp_path / "town.osm")
    w = build_world(f"osm:{osm}")
    assert len(w.network.edges) >= 8
    heights = sorted(float(h) for h, k in zip(w.solids.z1, w.solids.kind) if k == SolidKind.FACADE)
    assert heights == [10.0, 12.0]  # 3 levels * 3 m + 1 m; the height tag. Nothing synthesised
    assert w.stats["trees"] == 2 and len(w.solids.ell) == 2
    filled = build_world(f"osm:{osm},fill=1")
    assert filled.stats["buildings"] > 2 and filled.stats["trees"] > 2
    # The tagged tree lies where its lon/lat projects (between the first and second row of streets).
    import sumolib

    net = sumolib.net.readNet(str(w.network.net_file))
    tx, ty = net.convertLonLat2XY(11.5750 + 0.5 * 0.00135, 48.1370 + 0.7 * 0.0009)
    d = np.hypot(w.solids.ell[:, 0] - tx, w.solids.ell[:, 1] - ty)
    assert d.min() < 1e-6


def test_osm_gz_and_pbf_are_accepted(tmp_path):
    osm = write_small_town(tmp_path / "town.osm")
    gz = tmp_path / "town.osm.gz"
    gz.write_bytes(gzip.compress(osm.read_bytes()))
    w_gz = build_world(f"osm:{gz}")
    import osmium

    pbf = tmp_path / "town.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as writer:
        for obj in osmium.FileProcessor(str(osm)):
            writer.add(obj)
    w_pbf = build_world(f"osm:{pbf}")
    assert len(w_gz.network.edges) == len(w_pbf.network.edges) >= 8


def test_malformed_osm_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><node id='1' lat='x'")
    with pytest.raises(NetworkBuildError, match="bad.osm"):
        build_world(f"osm:{bad}")


def test_osm_without_drivable_road_is_a_clear_error(tmp_path):
    osm = write_small_town(tmp_path / "paths.osm", highway="footway")
    with pytest.raises(NetworkBuildError, match="no drivable road"):
        build_world(f"osm:{osm}")


def test_a_lane_width_reaches_the_network_and_the_default_keeps_every_earlier_spec():
    """``lane_m`` (the netgenerate kinds') sets every lane's width; at SUMO's 3.2 m it is left out of the
    canonical spec, so that the specs stored in split files keep their text and cache keys."""
    import json

    from localizer.query_splits import SPLIT_DIR

    spec = "grid:seed=3,blocks=1,block_m=60"
    wide = load_network(build_net_file(parse_world_spec(spec + ",lane_m=4.0")))
    plain = load_network(build_net_file(parse_world_spec(spec)))
    assert {round(lane.width_m, 2) for lane in wide.lanes} == {4.0}
    assert {round(lane.width_m, 2) for lane in plain.lanes} == {3.2}
    assert str(parse_world_spec(spec + ",lane_m=3.2")) == str(parse_world_spec(spec))
    assert "lane_m=4.0" in str(parse_world_spec(spec + ",lane_m=4"))
    for path in SPLIT_DIR.glob("*.json"):
        worlds = {q["world"] for q in json.loads(path.read_text())["queries"]}
        assert all(str(parse_world_spec(w)) == w for w in worlds), path.name
    with pytest.raises(WorldSpecError, match="outside"):
        parse_world_spec(spec + ",lane_m=9")


def test_a_random_world_of_one_way_roads_has_no_reverse_edge_and_the_default_keeps_every_earlier_spec():
    """``bidi`` (random worlds: the share of roads built two-way) reaches netgenerate; at 1 it is left out of the
    canonical spec."""
    spec = "random:seed=3,iterations=15"
    one_way = load_network(build_net_file(parse_world_spec(spec + ",bidi=0")))
    both = load_network(build_net_file(parse_world_spec(spec)))
    assert not any(e.has_opposite for e in one_way.edges.values())
    assert all(e.has_opposite for e in both.edges.values())
    assert str(parse_world_spec(spec + ",bidi=1")) == str(parse_world_spec(spec)) and "bidi" not in str(
        parse_world_spec(spec))


def test_a_grid_of_one_way_streets_alternates_them_keeps_its_ring_two_way_and_every_junction_reachable():
    """``bidi`` on a grid: a share 1 - bidi of its inner streets is one-way, neighbouring one-way streets of an axis
    running opposite ways; the boundary ring stays two-way, so every junction reaches every other; at 1 the option
    is left out of the canonical spec."""
    spec = "grid:seed=3,blocks=4,block_m=60"
    one_way = load_network(build_net_file(parse_world_spec(spec + ",bidi=0")))
    both = load_network(build_net_file(parse_world_spec(spec)))
    assert all(e.has_opposite for e in both.edges.values()) and len(both.edges) == 80  # 2 x 2 x 5 x 4 segments
    single = [e for e in one_way.edges.values() if not e.has_opposite]
    assert len(one_way.edges) == 80 - 24 and len(single) == 24  # 3 + 3 inner streets of 4 segments, each one-way
    # neighbouring one-way columns run opposite ways: their edges' mean heading differs by 180 deg
    by_x = {}
    for e in single:
        pts = np.asarray(e.lanes[0].shape)
        d = pts[-1] - pts[0]
        if abs(d[1]) > abs(d[0]):  # a column's segment
            by_x.setdefault(round(float(pts[:, 0].mean()) / 60), []).append(np.sign(d[1]))
    signs = [np.mean(by_x[k]) for k in sorted(by_x)]
    assert len(signs) == 3 and all(abs(v) == 1 for v in signs) and signs[0] == -signs[1] == signs[2]
    succ = {}
    for e in one_way.edges.values():
        succ.setdefault(e.from_node, set()).add(e.to_node)
    nodes = set(succ) | {n for v in succ.values() for n in v}
    for start in nodes:
        seen, todo = {start}, [start]
        while todo:
            for nxt in succ.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        assert seen == nodes
    assert str(parse_world_spec(spec + ",bidi=1")) == str(parse_world_spec(spec))


def test_a_grid_past_26_columns_makes_every_inner_street_one_way_too():
    """netgenerate names a grid's columns by two letters past 26 ("AA" = 0); every inner street is still found."""
    net = load_network(build_net_file(parse_world_spec("grid:seed=5,blocks=30,block_m=40,bidi=0")))
    single = sum(not e.has_opposite for e in net.edges.values())
    assert single == 2 * 29 * 30 and len(net.edges) == 2 * 2 * 31 * 30 - single  # 29 inner streets an axis
