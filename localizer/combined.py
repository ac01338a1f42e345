"""Two or more localizers on one query, their probability maps multiplied: ``seed+classical``.

The members fail in different ways. The seed's map is robust (it rarely puts its mass on the wrong
road) but coarse: its read-out cells are 0.8 m in the CPU configuration, and its lateral error is
0.4 m (median) under the filter. The classical matcher's map is sharp across the road (0.2 m
median) but, where the mapped ground image matches some other stretch better, wrong by many metres
(its lateral p90 12 m). Where both maps say something the product keeps the sharp peak inside the
robust band; where the second's map misses the first's entirely, its floor makes the product fall
back to the first's shape (the first member's map is the support, not floored: the order matters).
On 150 test2 queries with a filter-like prior (0.5 m and 0.3 deg off, told +-20 m and +-1 deg):
lateral < 1 m 81 % (seed), 72 % (classical), 97 % (the product); median 0.41 / 0.19 / 0.23 m, p90
1.28 / 12.3 / 0.55 m. Flooring the seed's map as well (0.05) scored the same there; a lower floor
on the classical's (0.02) let one of its outliers through (20.9 m), a higher one (0.1-0.5) refined
less (lateral < 1 m 94-87 %).

A member's map is smoothed (``smooth_m``, about its own cell size) and peak-normalised before the
product; members without a map (odometry, lm) add nothing to it. The fix is the product's sub-pixel
peak; its heading is that of the last member whose own fix lies within ``agree_m`` of that peak
(the first member's if none does): a refining member found its heading with its position, and where
its position is the product's its heading is the better one (test2, the paper's +-10 deg: heading
< 1 deg 26 % for the seed, 69 % for the classical matcher, 52 % for the product; under the filter's
+-1 deg neither moves far from the prior's, which the filter does not weigh: sim.fusion.make_fusion).
Its confidence is the product map's mass within 2 m of the peak, as the seed's is of its own. The
fix asks the particle filter to smooth its sharper map by 0.5 m (``Fix.map_sigma_m``; the filter's
own 1.0 m suits the seed's 0.8 m cells): in closed control (20 routes x 1000 m, default scenario)
lane departures 27 -> 19, steps departed 815 -> 575, lane offset p95 0.61 -> 0.54 m against 1.0 m.

A member with a ``fine_window`` (the classical matcher) also matches at full resolution (0.2 m, the
tile's, where the filter's particles lie; its coarse map's cells are 0.4 m) within ``window_m`` of
the prior, at headings around the prior's: where across the road it peaks, each along-road row
scaled to the same best value, 1 outside (see ``ClassicalMatcher.fine_window``). The product is
multiplied by ``1 + window_boost * window``: it sharpens the lateral position where the prior is
already close, as the filter's is, and pulls nothing along the road. On 150 test2 queries with the
prior above, an earlier form of the window (raw values in a box, 0 outside) with boost 0 / 1 / 3 /
10: lateral median 0.219 / 0.193 / 0.180 / 0.140 m, p90 0.52 / 0.44 / 0.43 / 0.40 m; but that one
pulled fixes toward the prior (suburb and osm longitudinal p95 in the drift benchmark 0.94 -> 1.34
and 0.64 -> 1.13 m). With the lateral-only window (boost 3; cvloop drift, consumer, filter), position
median / p95 and longitudinal p95 against none: default 0.35 / 0.74, 0.57 -> 0.30 / 0.63, 0.50;
suburb 0.43 / 1.04, 0.94 -> 0.35 / 0.90, 0.78; highway 0.28 / 0.88, 0.42 -> 0.26 / 0.93, 0.49; osm
0.38 / 0.88, 0.64 -> 0.32 / 0.76, 0.59 m. In closed control (20 routes x 1000 m) no lane departure
11 -> 13 of 20, lane departures 23 -> 8, steps departed 275 -> 110, lane offset p95 0.51 -> 0.40 m.
Under the paper's protocol (test2, 300 queries, +-20 m, +-10 deg) it changes nothing: lateral /
longitudinal / heading < 1 82.33 / 17.67 / 51.67 % against 82.33 / 17.67 / 52.00 %. About 10 ms a
query after the classical fix, whose prepared images it reuses (``ClassicalMatcher._prepared``).
"""

from __future__ import annotations

import cv2
import numpy as np

from localizer.base import Fix, Localizer, Query
from localizer.classical import parabola_offset


class MapProduct:
    def __init__(self, members: list[Localizer], smooth_m: list[float], floor: float = 0.05,
                 confidence_radius_m: float = 2.0, agree_m: float = 2.0, map_sigma_m: float = 0.5,
                 window_boost: float = 3.0, window_m: float = 2.0) -> None:
        if len(members) < 2 or len(smooth_m) != len(members):
            raise ValueError("a map product needs two or more members and one smoothing per member")
        if not 0.0 < floor < 1.0:
            raise ValueError(f"floor {floor} is not in (0, 1)")
        self.members, self.smooth_m, self.floor = list(members), list(smooth_m), floor
        self.confidence_radius_m = confidence_radius_m
        self.agree_m = agree_m
        self.map_sigma_m = map_sigma_m
        self.window_boost, self.window_m = window_boost, window_m
        self.name = "+".join(m.name for m in members)

    def combine(self, q: Query, fixes: list[Fix], windows: list[np.ndarray] | None = None) -> Fix:
        """The combined fix of the members' ``fixes`` to ``q`` (see the module's docstring); ``windows``:
        members' lateral windows around the prior (``fine_window``), each multiplying the product by
        ``1 + window_boost * window``."""
        geo, f = q.tile_geo, self.floor
        mapped = [(x, s) for x, s in zip(fixes, self.smooth_m) if x.prob is not None and np.any(x.prob > 0)]
        if len(mapped) < 2:  # nothing to combine: the first member with a map, or the first member
            return mapped[0][0] if mapped else fixes[0]
        maps = []
        for fix, s in mapped:
            m = np.asarray(fix.prob, np.float32)
            if s > 0:
                m = cv2.GaussianBlur(m, (0, 0), s / geo.m_per_px)
            maps.append(m / max(float(m.max()), 1e-12))
        # The first map is the support; each other reweighs inside it, floored (a map that misses the
        # support entirely leaves its shape: with a floor on both, two disjoint peaks would tie).
        prob = maps[0]
        for m in maps[1:]:
            prob = prob * (f + (1.0 - f) * m)
        for w in windows or []:
            prob = prob * (1.0 + self.window_boost * w)
        prob /= float(prob.sum())
        v, u = np.unravel_index(int(np.argmax(prob)), prob.shape)
        du = parabola_offset(*prob[v, u - 1:u + 2]) if 0 < u < prob.shape[1] - 1 else 0.0
        dv = parabola_offset(*prob[v - 1:v + 2, u]) if 0 < v < prob.shape[0] - 1 else 0.0
        xy = np.asarray(geo.xy_from_uv(np.array([u + du, v + dv], float)), float).reshape(2)
        r = max(1, int(round(self.confidence_radius_m / geo.m_per_px)))
        conf = float(prob[max(0, v - r):v + r + 1, max(0, u - r):u + r + 1].sum())
        agree = [x for x in fixes if np.hypot(*(np.asarray(x.xy, float) - xy)) <= self.agree_m]
        yaw = agree[-1].yaw_rad if agree else fixes[0].yaw_rad
        return Fix(xy, yaw, conf, prob,
                   {"members": [{"xy": x.xy.tolist(), "yaw_rad": x.yaw_rad, "confidence": x.confidence}
                                for x in fixes]}, map_sigma_m=self.map_sigma_m)

    def localize(self, q: Query) -> Fix:
        fixes = [m.localize(q) for m in self.members]
        windows = [m.fine_window(q, self.window_m) for m in self.members
                   if self.window_boost > 0 and hasattr(m, "fine_window")]
        return self.combine(q, fixes, windows)
