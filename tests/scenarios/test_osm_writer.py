"""The small OSM writer (scenarios.osm_writer): valid OSM XML, ids in order, tags escaped, areas closed."""

import xml.etree.ElementTree as ET

from scenarios.osm_writer import OsmWriter


def test_nodes_ways_and_areas_are_written_with_escaped_tags_and_bounds(tmp_path):
    w = OsmWriter()
    a = w.node(52.5, 13.4)
    b = w.node(52.501, 13.401, {"highway": "traffic_signals"})
    road = w.way([a, b], {"highway": "residential", "name": 'Ost "Allee" & <1>'})
    area = w.area([(52.5002, 13.4002), (52.5002, 13.4006), (52.5006, 13.4006)], {"building": "yes"})
    root = ET.parse(w.write(tmp_path / "m.osm")).getroot()
    assert root.tag == "osm" and root.get("version") == "0.6"
    bounds = root.find("bounds")
    assert float(bounds.get("minlat")) == 52.5 and float(bounds.get("maxlon")) == 13.401
    nodes = {int(n.get("id")): n for n in root.iter("node")}
    ways = {int(x.get("id")): x for x in root.iter("way")}
    assert (a, b) == (1, 2) and len(nodes) == 5 and set(ways) == {road, area}
    assert nodes[b].find("tag").attrib == {"k": "highway", "v": "traffic_signals"}
    tags = {t.get("k"): t.get("v") for t in ways[road].iter("tag")}
    assert tags == {"highway": "residential", "name": 'Ost "Allee" & <1>'}
    refs = [int(nd.get("ref")) for nd in ways[area].iter("nd")]
    assert len(refs) == 4 and refs[0] == refs[-1] and all(r in nodes for r in refs)
