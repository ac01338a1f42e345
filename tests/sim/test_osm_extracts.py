"""Real-format OSM extracts: what a bounding-box extract of a city has, imported and counted."""

import math

import numpy as np
import pytest

from benchmarks.cli import main
from errors import CvloopError
from sim.spec import parse_world_spec
from sim.world import build_world

LAT0, LON0 = 48.14, 11.57
M_LAT = 1 / 111_320.0
M_LON = 1 / (111_320.0 * math.cos(math.radians(LAT0)))


class Extract:
    """An OSM XML file built in metres east / north of (LAT0, LON0)."""

    def __init__(self):
        self.nodes, self.ways, self.rels = {}, [], []
        self._node, self._way = 0, 100

    def node(self, x, y, tags=None):
        self._node += 1
        self.nodes[self._node] = (LAT0 + y * M_LAT, LON0 + x * M_LON, tags or {})
        return self._node

    def way(self, refs, tags):
        self._way += 1
        self.ways.append((self._way, list(refs), tags))
        return self._way

    def box(self, x, y, w, h):
        r = [self.node(x, y), self.node(x + w, y), self.node(x + w, y + h), self.node(x, y + h)]
        return r + [r[0]]

    def write(self, path):
        tag = lambda tags: "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())  # noqa: E731
        lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="crossview-loop test">']
        for i, (la, lo, tags) in self.nodes.items():
            lines.append(f' <node id="{i}" version="1" lat="{la:.7f}" lon="{lo:.7f}">{tag(tags)}</node>')
        for i, refs, tags in self.ways:
            nds = "".join(f'<nd ref="{r}"/>' for r in refs)
            lines.append(f' <way id="{i}" version="1">{nds}{tag(tags)}</way>')
        for i, members, tags in self.rels:
            m = "".join(f'<member type="{t}" ref="{r}" role="{role}"/>' for t, r, role in members)
            lines.append(f' <relation id="{i}" version="1">{m}{tag(tags)}</relation>')
        path.write_text("\n".join(lines + ["</osm>"]) + "\n")
        return path


def town(missing: bool = True) -> Extract:
    """A 3 x 3 block grid (120 m) with every case: a building with a height tag, a multipolygon building
    with a courtyard, an outline with two building:part pieces, a route relation, trees, a tree row; with
    ``missing``, what a cut extract has: a road, a building and a tree row referencing nodes that are not
    in the file, and a multipolygon whose member is not."""
    e = Extract()
    grid = {(i, j): e.node(i * 120.0, j * 120.0) for i in range(4) for j in range(4)}
    for j in range(4):
        e.way([grid[(i, j)] for i in range(4)], {"highway": "residential"})
    for i in range(4):
        e.way([grid[(i, j)] for j in range(4)], {"highway": "residential"})
    e.way(e.box(15, 15, 20, 15), {"building": "yes", "height": "12 m"})
    outer, inner = e.way(e.box(140, 15, 40, 40), {}), e.way(e.box(152, 27, 16, 16), {})
    members = [("way", outer, "outer"), ("way", inner, "inner")]
    e.rels.append((900, members, {"type": "multipolygon", "building": "yes"}))
    e.way(e.box(260, 15, 40, 20), {"building": "yes", "building:levels": "3"})
    e.way(e.box(260, 15, 20, 20), {"building:part": "yes", "height": "18"})
    e.way(e.box(280, 15, 20, 20), {"building:part": "yes", "height": "9"})
    e.rels.append((901, [("way", 101, ""), ("way", 102, "")], {"type": "route", "route": "bus"}))
    for k in range(5):
        e.node(20 + 8 * k, 60, {"natural": "tree"})
    e.way([e.node(130, 100), e.node(170, 100), e.node(210, 100)], {"natural": "tree_row"})
    if missing:
        e.way([grid[(3, 1)], 999001, 999002], {"highway": "residential"})
        a = e.node(375, 15)
        e.way([a, e.node(395, 15), 999003, e.node(375, 35), a], {"building": "yes"})
        e.way([e.node(250, 100), 999004, e.node(290, 100), e.node(330, 100)], {"natural": "tree_row"})
        e.rels.append((902, [("way", 999100, "outer")], {"type": "multipolygon", "building": "yes"}))
    return e


@pytest.fixture(scope="module")
def extract(tmp_path_factory):
    return town().write(tmp_path_factory.mktemp("osm") / "town.osm")


def test_an_extract_with_every_hard_case_imports_and_counts_what_it_skipped(extract):
    w = build_world(f"osm:{extract}")
    s = w.summary()
    # the plain building, the courtyard one, the two parts (their outline replaced by them)
    assert s["buildings"] == 4
    assert s["osm_skipped"] == {"buildings_incomplete": 2, "courtyards_filled": 1, "outlines_replaced_by_parts": 1,
                                "tree_row_gaps": 1}
    assert s["trees"] == 5 + 8 + 4  # single trees, the whole row (2 x 4), the row's stretch after its gap
    from sim.network import build_net_file, osm_source, read_osm_features

    spec = parse_world_spec(f"osm:{extract}")
    feats = read_osm_features(osm_source(spec), build_net_file(spec), np.random.default_rng(0), lambda rng: 7.0)
    heights = sorted(round(b.height_m, 1) for b in feats.buildings)
    assert heights == [7.0, 9.0, 12.0, 18.0]  # the courtyard one has no height tag; the parts have their own
    assert w.network.total_length_m > 2000.0  # the roads, the one cut by the edge included


def test_a_bounding_box_crop_keeps_the_ways_that_cross_its_edge(extract, tmp_path):
    west = f"osm:{extract},bbox={LON0 - 0.0005},{LAT0 - 0.0005},{LON0 + 250 * M_LON},{LAT0 + 400 * M_LAT}"
    spec = parse_world_spec(west)
    assert str(parse_world_spec(str(spec))) == str(spec)  # the bbox's commas survive a round trip
    w = build_world(spec)
    assert 2000.0 < w.network.total_length_m < build_world(f"osm:{extract}").network.total_length_m
    assert w.summary()["buildings"] == 2  # the plain and the courtyard one; the parts at 260-300 m are cut
    with pytest.raises(CvloopError, match="holds no node"):
        build_world(f"osm:{extract},bbox=12.0,49.0,12.1,49.1")
    with pytest.raises(CvloopError, match="bbox"):
        parse_world_spec(f"osm:{extract},bbox=11.6,48.1,11.5,48.2")  # west of east


def test_an_extract_is_rendered_and_driven(extract, tmp_path):
    out = tmp_path / "render"
    assert main(["render", "--world", f"osm:{extract}", "--map", "--out", str(out)]) == 0
    import cv2

    top = cv2.imread(str(out / "map.png"))
    assert top is not None and top.std() > 10
    run = tmp_path / "run"
    assert main(["run", "--world", f"osm:{extract}", "--route-m", "200", "--localizer", "oracle", "--quiet",
                 "--out", str(run)]) == 0


def test_a_file_with_no_drivable_road_is_one_line(tmp_path, capsys):
    e = Extract()
    e.way(e.box(0, 0, 20, 20), {"building": "yes"})
    e.way([e.node(0, 50), e.node(100, 50)], {"highway": "footway"})
    path = e.write(tmp_path / "paths.osm")
    assert main(["render", "--world", f"osm:{path}", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no drivable road" in err[0]
