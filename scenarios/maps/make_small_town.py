"""Writes ``small_town.osm`` (committed): an invented town of about 600 x 450 m near 48.14 N 11.57 E.

A curved main road crossed by side streets, a ring road piece, tagged buildings (heights from
``height`` or ``building:levels``; some untagged) and trees (single and a tree row). Deterministic:
``python scenarios/maps/make_small_town.py`` rewrites the same file.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

from scenarios.osm_writer import OsmWriter

LAT0, LON0 = 48.1400, 11.5700
M_LAT = 1.0 / 111_200.0  # degrees per metre, north
M_LON = 1.0 / (111_200.0 * math.cos(math.radians(LAT0)))  # degrees per metre, east


def ll(x: float, y: float) -> tuple[float, float]:
    return LAT0 + y * M_LAT, LON0 + x * M_LON


def main(path: Path = Path(__file__).with_name("small_town.osm")) -> Path:
    rnd = random.Random(7)
    w = OsmWriter()
    junction = {}

    def jnode(x, y):
        key = (round(x), round(y))
        if key not in junction:
            junction[key] = w.node(*ll(x, y))
        return junction[key]

    # Main road: a gentle S-curve west -> east, y = 40 sin(x / 120).
    xs = list(range(0, 601, 20))
    main_pts = [(x, 225 + 40 * math.sin(x / 120.0)) for x in xs]
    side_x = [60, 180, 300, 420, 540]
    refs = [jnode(x, y) if x in side_x else w.node(*ll(x, y)) for x, y in main_pts]
    w.way(refs, {"highway": "secondary", "name": "Hauptstrasse", "lanes": 2})
    # Side streets north and south of the main road, slightly slanted.
    for i, x in enumerate(side_x):
        y0 = 225 + 40 * math.sin(x / 120.0)
        for sign, name in ((1, "N"), (-1, "S")):
            pts = [(x + sign * k * 2.0 + (i % 2) * k, y0 + sign * k * 20.0) for k in range(1, 10)]
            refs = [jnode(x, y0)] + [w.node(*ll(px, py)) for px, py in pts[:-1]] + [jnode(*pts[-1])]
            w.way(refs, {"highway": "residential", "name": f"{name}{i}"})
    # Back streets joining the side-street ends.
    for sign, name in ((1, "Nordring"), (-1, "Suedring")):
        ends = []
        for i, x in enumerate(side_x):
            y0 = 225 + 40 * math.sin(x / 120.0)
            ends.append((x + sign * 9 * 2.0 + (i % 2) * 9, y0 + sign * 9 * 20.0))
        w.way([jnode(*e) for e in ends], {"highway": "tertiary", "name": name})
    # Buildings along the main road's north and south sides, between the side streets.
    for a, b in zip(side_x[:-1], side_x[1:]):
        x = a + 14
        while x < b - 20:
            front = rnd.uniform(10, 18)
            for sign in (1, -1):
                y = 225 + 40 * math.sin((x + front / 2) / 120.0)
                near = y + sign * rnd.uniform(11, 14)
                depth = rnd.uniform(10, 18)
                far = near + sign * depth
                tags = {"building": "yes"}
                r = rnd.random()
                if r < 0.4:
                    tags["height"] = f"{rnd.uniform(9, 24):.1f}"
                elif r < 0.8:
                    tags["building:levels"] = rnd.randint(2, 6)
                corners = [ll(x, near), ll(x + front, near), ll(x + front, far), ll(x, far)]
                w.area(corners if sign < 0 else corners[::-1], tags)
            x += front + rnd.uniform(1.5, 5)
    # Street trees along the main road and a tree row on the northern ring.
    for x in range(10, 600, 14):
        if rnd.random() < 0.7:
            y = 225 + 40 * math.sin(x / 120.0)
            w.node(*ll(x, y + 7.5 * rnd.choice((1, -1))), {"natural": "tree"})
    row = [w.node(*ll(x, 420 + 8)) for x in range(80, 520, 40)]
    w.way(row, {"natural": "tree_row"})
    return w.write(path)


if __name__ == "__main__":
    print(main())
