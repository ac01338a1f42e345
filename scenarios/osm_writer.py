"""A tiny OpenStreetMap XML writer (nodes, ways, tags), for the shipped example map and the tests."""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr


class OsmWriter:
    def __init__(self) -> None:
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self._next = 1
        self.lat: list[float] = []
        self.lon: list[float] = []

    def node(self, lat: float, lon: float, tags: dict | None = None) -> int:
        i = self._next
        self._next += 1
        t = "".join(f"<tag k={quoteattr(k)} v={quoteattr(str(v))}/>" for k, v in (tags or {}).items())
        self.nodes.append(f'<node id="{i}" version="1" lat="{lat:.7f}" lon="{lon:.7f}">{t}</node>')
        self.lat.append(lat)
        self.lon.append(lon)
        return i

    def way(self, refs: list[int], tags: dict) -> int:
        i = self._next
        self._next += 1
        nd = "".join(f'<nd ref="{r}"/>' for r in refs)
        t = "".join(f"<tag k={quoteattr(k)} v={quoteattr(str(v))}/>" for k, v in tags.items())
        self.ways.append(f'<way id="{i}" version="1">{nd}{t}</way>')
        return i

    def area(self, corners: list[tuple[float, float]], tags: dict) -> int:
        refs = [self.node(lat, lon) for lat, lon in corners]
        return self.way(refs + refs[:1], tags)

    def write(self, path: Path) -> Path:
        bounds = (f'<bounds minlat="{min(self.lat):.7f}" minlon="{min(self.lon):.7f}" '
                  f'maxlat="{max(self.lat):.7f}" maxlon="{max(self.lon):.7f}"/>')
        path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="crossview-loop">\n'
                        + bounds + "\n" + "\n".join(self.nodes + self.ways) + "\n</osm>\n")
        return path
