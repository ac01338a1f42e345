"""Small OSM files written by the tests (coordinates near 48.137 N, 11.575 E)."""

from pathlib import Path

LAT0, LON0 = 48.1370, 11.5750
DLAT, DLON = 0.0009, 0.00135  # about 100 m each


def _node(i, lat, lon, tags=()):
    t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags)
    return f'<node id="{i}" version="1" lat="{lat:.7f}" lon="{lon:.7f}">{t}</node>'


def _way(i, refs, tags):
    nd = "".join(f'<nd ref="{r}"/>' for r in refs)
    t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags)
    return f'<way id="{i}" version="1">{nd}{t}</way>'


def write_small_town(path: Path, highway: str = "residential") -> Path:
    """A 3 x 3 node street grid, two buildings (one with height, one with levels) and two trees."""
    nodes, ways = [], []
    for r in range(3):
        for c in range(3):
            nodes.append(_node(1 + r * 3 + c, LAT0 + r * DLAT, LON0 + c * DLON))
    for r in range(3):
        ways.append(_way(100 + r, [1 + r * 3 + c for c in range(3)], [("highway", highway), ("name", f"R{r}")]))
    for c in range(3):
        ways.append(_way(200 + c, [1 + r * 3 + c for r in range(3)], [("highway", highway), ("name", f"C{c}")]))
    # Building A (height 12 m) inside the first block, building B (3 levels) inside the second.
    for b, (lat, lon, tags) in enumerate([(LAT0 + 0.3 * DLAT, LON0 + 0.3 * DLON, [("building", "yes"), ("height", "12")]),
                                          (LAT0 + 1.3 * DLAT, LON0 + 1.3 * DLON, [("building", "house"), ("building:levels", "3")])]):
        ids = []
        for k, (dy, dx) in enumerate([(0, 0), (0, 1), (1, 1), (1, 0)]):
            nid = 1000 + 10 * b + k
            nodes.append(_node(nid, lat + dy * 0.3 * DLAT, lon + dx * 0.3 * DLON))
            ids.append(nid)
        ways.append(_way(300 + b, ids + ids[:1], tags))
    nodes.append(_node(2000, LAT0 + 0.7 * DLAT, LON0 + 0.5 * DLON, [("natural", "tree")]))
    nodes.append(_node(2001, LAT0 + 1.7 * DLAT, LON0 + 0.5 * DLON, [("natural", "tree")]))
    xml = ('<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="crossview-loop tests">\n'
           f'<bounds minlat="{LAT0 - 0.0005}" minlon="{LON0 - 0.0005}" maxlat="{LAT0 + 2 * DLAT + 0.0005}" '
           f'maxlon="{LON0 + 2 * DLON + 0.0005}"/>\n' + "\n".join(nodes + ways) + "\n</osm>\n")
    path.write_text(xml)
    return path
