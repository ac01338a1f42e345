"""Two or more localizers on one query, their probability maps multiplied: ``seed+classical``.

The members fail in different ways: the seed's map is robust (its mass rarely lies on the wrong road) but
coarse (0.8 m read-out cells in the CPU configuration); the classical matcher's is sharp across the road but,
where the mapped ground image matches another stretch better, wrong by many metres. The product keeps the sharp
peak inside the robust band: the first member's map is the support (not floored; the order matters), every
other member's is floored (``floor``) and multiplies it; members without a map (odometry, lm) add nothing.

* Each member's map is smoothed (``smooth_m``, about its own cell size) and peak-normalised first.
* The fix is the product's sub-pixel peak. Its heading (``heading``) is the first member's (``"first"``, the
  default: the seed's own heading, better than the classical matcher's), or that of the last member whose own fix
  lies within ``agree_m`` of the peak, the first member's if none does (``"refining"``: a refining member found its
  heading with its position).
* Its confidence is the product's mass within ``confidence_radius_m`` of the peak; it asks the particle filter
  to smooth the sharper map by ``map_sigma_m`` (``Fix.map_sigma_m``).
* A member with a ``fine_window`` (the classical matcher) also matches at the tile's full resolution within
  ``window_m`` of the prior: where across the road it peaks, each along-road row scaled to the same best value,
  1 outside. The product is multiplied by ``1 + window_boost * window``, which sharpens the lateral position
  near the prior and pulls nothing along the road.

The measurements behind ``floor``, ``map_sigma_m``, ``window_boost`` and ``heading`` are in ``docs/findings.md``.
"""

from __future__ import annotations

import cv2
import numpy as np

from localizer.base import Fix, Localizer, Pose, Query, ask
from localizer.classical import parabola_offset


class MapProduct:
    def __init__(self, members: list[Localizer], smooth_m: list[float], floor: float = 0.05,
                 confidence_radius_m: float = 2.0, agree_m: float = 2.0, map_sigma_m: float = 0.5,
                 window_boost: float = 3.0, window_m: float = 2.0, heading: str = "first") -> None:
        if len(members) < 2 or len(smooth_m) != len(members):
            raise ValueError("a map product needs two or more members and one smoothing per member")
        if not 0.0 < floor < 1.0:
            raise ValueError(f"floor {floor} is not in (0, 1)")
        if heading not in ("first", "refining"):
            raise ValueError(f"heading {heading!r}: 'first' or 'refining'")
        self.heading = heading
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
        yaw = agree[-1].yaw_rad if agree and self.heading == "refining" else fixes[0].yaw_rad
        return Fix(xy, yaw, conf, prob,
                   {"members": [{"xy": x.xy.tolist(), "yaw_rad": x.yaw_rad, "confidence": x.confidence}
                                for x in fixes]}, map_sigma_m=self.map_sigma_m)

    def localize(self, q: Query) -> Fix:
        return self.localize_with_truth(q, None)

    def localize_with_truth(self, q: Query, truth: Pose | None) -> Fix:
        """The product's fix; ``truth`` reaches the privileged members only (:func:`localizer.base.ask`)."""
        fixes = [ask(m, q, truth) for m in self.members]
        windows = [m.fine_window(q, self.window_m) for m in self.members
                   if self.window_boost > 0 and hasattr(m, "fine_window")]
        return self.combine(q, fixes, windows)
