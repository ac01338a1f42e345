"""Small OSM files written by the tests (coordinates near 48.137 N, 11.575 E)."""

from pathlib import Path

from scenarios.osm_writer import OsmWriter

LAT0, LON0 = 48.1370, 11.5750
DLAT, DLON = 0.0009, 0.00135  # about 100 m each


def write_small_town(path: Path, highway: str = "residential") -> Path:
    """A 3 x 3 node street grid, two buildings (one with height, one with levels) and two trees."""
    w = OsmWriter()
    grid = [[w.node(LAT0 + r * DLAT, LON0 + c * DLON) for c in range(3)] for r in range(3)]
    for r in range(3):
        w.way(grid[r], {"highway": highway, "name": f"R{r}"})
    for c in range(3):
        w.way([grid[r][c] for r in range(3)], {"highway": highway, "name": f"C{c}"})
    for lat, lon, tags in [(LAT0 + 0.3 * DLAT, LON0 + 0.3 * DLON, {"building": "yes", "height": "12"}),
                           (LAT0 + 1.3 * DLAT, LON0 + 1.3 * DLON, {"building": "house", "building:levels": "3"})]:
        d_lat, d_lon = 0.3 * DLAT, 0.3 * DLON
        w.area([(lat, lon), (lat, lon + d_lon), (lat + d_lat, lon + d_lon), (lat + d_lat, lon)], tags)
    w.node(LAT0 + 0.7 * DLAT, LON0 + 0.5 * DLON, {"natural": "tree"})
    w.node(LAT0 + 1.7 * DLAT, LON0 + 0.5 * DLON, {"natural": "tree"})
    return w.write(path)
