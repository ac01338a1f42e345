"""A classical (non-learned) matcher: inverse perspective mapping + normalised cross-correlation.

For each candidate heading the ground image is mapped onto the ground plane through the camera's
ground-plane homography (:func:`frames.H_pixel_from_ground`), straight into the satellite tile's
pixel grid with the camera at the prior position; the near ground band (3..25 m ahead, 9 m to either side) is kept.
Both images
are reduced to local-contrast-normalised grey (so that exposure, colour shift and season matter
less), and the template is slid over the search window with masked normalised cross-correlation.
Coarse to fine: all headings at half resolution, then the best few at full resolution in a small
window, with parabolic sub-pixel and sub-step refinement.

Objects that stand up from the ground (buildings, cars, trees) do not obey the ground-plane
homography and are smeared by the mapping: this is the weakness a learned model should overcome.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

import frames
from localizer.base import Fix, Query


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def normalise(gray: np.ndarray, mask: np.ndarray | None = None, sigma_px: float = 6.0) -> np.ndarray:
    """Local contrast normalisation ((g - local mean) / local std), masked-aware."""
    m = np.ones_like(gray) if mask is None else mask.astype(np.float32)
    w = cv2.GaussianBlur(m, (0, 0), sigma_px) + 1e-6
    mu = cv2.GaussianBlur(gray * m, (0, 0), sigma_px) / w
    d = (gray - mu) * m
    var = cv2.GaussianBlur(d * d, (0, 0), sigma_px) / w
    return (d / np.sqrt(var + 4.0)).astype(np.float32)


def parabola_offset(a: float, b: float, c: float) -> float:
    """Offset in (-0.5, 0.5) of the extremum of the parabola through (-1, a), (0, b), (1, c)."""
    den = a - 2.0 * b + c
    return 0.0 if abs(den) < 1e-12 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


class ClassicalMatcher:
    name = "classical"
    map_smoothing_m = 0.5  # its map is the coarse scores' softmax, at twice a 0.2 m/px tile's cells (combined.py)
    NORM_SIGMA_M = 1.2  # local-contrast normalisation scale [m], the same at both resolutions

    def __init__(
        self,
        min_range_m: float = 3.0,
        max_range_m: float = 25.0,
        max_lateral_m: float = 9.0,
        coarse_step_deg: float = 2.0,
        fine_step_deg: float = 0.5,
        fine_window_m: float = 2.0,
        temperature: float = 0.03,
        distinct_m: float = 4.0,
        margin_scale: float = 0.1,
    ) -> None:
        self.min_range_m = min_range_m
        self.max_range_m = max_range_m
        self.max_lateral_m = max_lateral_m
        self.coarse_step_deg = coarse_step_deg
        self.fine_step_deg = fine_step_deg
        self.fine_window_m = fine_window_m
        self.temperature = temperature
        self._last: tuple | None = None  # (query, its _prepared inputs)
        self.distinct_m = distinct_m
        self.margin_scale = margin_scale

    # -- templates -----------------------------------------------------------------------------
    def _image_mask(self, q: Query) -> np.ndarray:
        """Pixels whose ground point lies min..max range ahead and within +-max_lateral_m sideways
        (beyond that, the mapping mostly smears building walls across the ground)."""
        K, h = q.intrinsics, q.mount.height_m
        v = np.arange(K.height, dtype=float)[:, None]
        u = np.arange(K.width, dtype=float)[None, :]
        with np.errstate(divide="ignore"):
            z = np.where(v > K.cy + 0.5, K.fy * h / (v - K.cy), np.inf)
        lateral = np.abs((u - K.cx) / K.fx * z)
        return ((z >= self.min_range_m) & (z <= self.max_range_m) & (lateral <= self.max_lateral_m)).astype(np.uint8)

    def _template(
        self,
        q: Query,
        gray: np.ndarray,
        img_mask: np.ndarray,
        yaw: float,
        geo: frames.TileGeoref,
        sigma_px: float = 6.0,
    ):
        """Ground image mapped onto the tile grid ``geo`` for heading ``yaw``: (template, mask, bbox)."""
        A = np.vstack([geo.A_uv_from_xy, [0.0, 0.0, 1.0]])
        H = frames.H_pixel_from_ground(q.prior_xy, yaw, q.intrinsics.K, q.mount) @ np.linalg.inv(A)  # tile px -> img px
        size = (geo.width, geo.height)
        mask = cv2.warpPerspective(img_mask, H, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        ys, xs = np.nonzero(mask)
        if len(xs) < 50:
            return None
        x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        # Warp only the bounding box: shift the output by (x0, y0).
        T = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
        warped = cv2.warpPerspective(gray, H @ T, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        m = mask[y0:y1, x0:x1]
        return normalise(warped, m, sigma_px), m, (x0, y0)

    def _scores(self, q, gray, img_mask, tile_n, geo, yaws, centre_px, half_px, sigma_px):
        """Masked NCC of each heading's template over a window of +-half_px around centre_px.

        Returns scores [n_yaw, 2 half + 1, 2 half + 1] (rows: v offset, cols: u offset from the
        template's prior placement) with -1 where a heading has no template.
        """
        out = np.full((len(yaws), 2 * half_px + 1, 2 * half_px + 1), -1.0, np.float32)
        H, W = tile_n.shape
        for i, yaw in enumerate(yaws):
            t = self._template(q, gray, img_mask, yaw, geo, sigma_px)
            if t is None:
                continue
            tmpl, m, (x0, y0) = t
            # The template sits at (x0, y0) when the camera is at the prior; shift it by the offsets
            # of the window (centre_px is the offset of the window's centre).
            sx, sy = x0 + centre_px[0] - half_px, y0 + centre_px[1] - half_px
            ex, ey = sx + tmpl.shape[1] + 2 * half_px, sy + tmpl.shape[0] + 2 * half_px
            if sx < 0 or sy < 0 or ex > W or ey > H:  # keep the window inside the tile
                pad = max(-sx, -sy, ex - W, ey - H, 0)
                src = cv2.copyMakeBorder(tile_n, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
                sx, sy, ex, ey = sx + pad, sy + pad, ex + pad, ey + pad
            else:
                src = tile_n
            res = cv2.matchTemplate(src[sy:ey, sx:ex], tmpl, cv2.TM_CCOEFF_NORMED, mask=m.astype(np.float32))
            out[i] = np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0)
        return out

    def _prepared(self, q: Query) -> tuple:
        """(ground gray, image mask, tile gray, full-resolution normalised tile) of ``q``, kept for the
        last query: localizer.combined asks both ``localize`` and ``fine_window`` of one query."""
        if self._last is None or self._last[0] is not q:
            tile_gray = _gray(q.tile)
            tile_f = normalise(tile_gray, sigma_px=self.NORM_SIGMA_M / q.tile_geo.m_per_px)
            self._last = (q, (_gray(q.ground), self._image_mask(q), tile_gray, tile_f))
        return self._last[1]

    # -- the fix -------------------------------------------------------------------------------
    def localize(self, q: Query) -> Fix:
        geo = q.tile_geo
        gray, img_mask, tile_gray, tile_f = self._prepared(q)
        # Coarse: half resolution, every heading of the prior's range.
        geo_c = frames.TileGeoref(geo.center_xy, geo.m_per_px * 2, geo.width // 2, geo.height // 2, geo.rotation_rad)
        sigma_m = self.NORM_SIGMA_M
        tile_c = normalise(
            cv2.resize(tile_gray, (geo_c.width, geo_c.height), interpolation=cv2.INTER_AREA),
            sigma_px=sigma_m / geo_c.m_per_px,
        )
        half_rng = math.radians(q.rotation_range_deg) / 2
        n_yaw = max(1, int(round(2 * half_rng / math.radians(self.coarse_step_deg)))) + 1
        yaws = q.prior_yaw_rad + np.linspace(-half_rng, half_rng, n_yaw) if n_yaw > 1 else np.array([q.prior_yaw_rad])
        half_c = int(math.ceil(q.search_range_m / 2 / geo_c.m_per_px))
        # The prior sits at the tile centre; offsets are relative to it.
        prior_uv_c = geo_c.uv_from_xy(q.prior_xy)
        centre_c = (
            int(round(prior_uv_c[0] - (geo_c.width - 1) / 2)),
            int(round(prior_uv_c[1] - (geo_c.height - 1) / 2)),
        )
        sc = self._scores(q, gray, img_mask, tile_c, geo_c, yaws, centre_c, half_c, sigma_m / geo_c.m_per_px)
        best = np.unravel_index(int(np.argmax(sc)), sc.shape)
        yaw_c = float(yaws[best[0]])
        off_c = np.array([best[2] - half_c + centre_c[0], best[1] - half_c + centre_c[1]], float)  # coarse px
        # Fine: full resolution, headings around the coarse one, a small window around its position.
        fine_yaws = yaw_c + np.radians(np.arange(-2, 3) * self.fine_step_deg)
        half_f = int(math.ceil(self.fine_window_m / geo.m_per_px))
        centre_f = (int(round(off_c[0] * 2)), int(round(off_c[1] * 2)))
        sf = self._scores(q, gray, img_mask, tile_f, geo, fine_yaws, centre_f, half_f, sigma_m / geo.m_per_px)
        bi, bv, bu = np.unravel_index(int(np.argmax(sf)), sf.shape)
        du = parabola_offset(*sf[bi, bv, bu - 1 : bu + 2]) if 0 < bu < sf.shape[2] - 1 else 0.0
        dv = parabola_offset(*sf[bi, bv - 1 : bv + 2, bu]) if 0 < bv < sf.shape[1] - 1 else 0.0
        dy = parabola_offset(*sf[bi - 1 : bi + 2, bv, bu]) if 0 < bi < len(fine_yaws) - 1 else 0.0
        off = np.array([bu - half_f + centre_f[0] + du, bv - half_f + centre_f[1] + dv])  # tile px from prior
        yaw = float(frames.wrap_pi(fine_yaws[bi] + dy * math.radians(self.fine_step_deg)))
        prior_uv = geo.uv_from_xy(q.prior_xy)
        xy = geo.xy_from_uv(prior_uv + off)
        prob, conf = self._probability(sc, half_c, centre_c, geo_c, geo)
        return Fix(xy, yaw, conf, prob, {"score": float(sf[bi, bv, bu]), "coarse_yaw_rad": yaw_c})

    def fine_window(self, q: Query, half_m: float = 2.0) -> np.ndarray:
        """[H, W] in [0, 1] on the tile grid: where across the road the full-resolution match peaks near
        the prior, and nothing about where along it.

        The match (the fine stage's headings around the prior's, the best per position, a softmax of the
        NCC peak-normalised) covers a disc of ``half_m`` around the prior position, at the tile's 0.2 m
        cells, where a filter's particles lie (the coarse map's cells are 0.4 m). Each row along the
        prior's heading (0.2 m wide) is divided by its own maximum, and outside the disc the window is 1:
        every along-road position keeps the same best value, so the window sharpens the lateral position
        without pulling the longitudinal one toward the prior (the fix is the filter's evidence; a window
        that favoured the prior's surroundings counted the filter's own belief twice: with raw values in
        a box, 0 outside, the drift benchmark's suburb and osm longitudinal p95 rose 0.94 -> 1.34 and
        0.64 -> 1.13 m). All 1 (no information) where no heading has a template.
        """
        geo = q.tile_geo
        out = np.ones((geo.height, geo.width), np.float32)
        gray, img_mask, _, tile_f = self._prepared(q)
        yaws = q.prior_yaw_rad + np.radians(np.arange(-2, 3) * self.fine_step_deg)
        half = int(math.ceil(half_m / geo.m_per_px))
        sigma_px = self.NORM_SIGMA_M / geo.m_per_px
        s = self._scores(q, gray, img_mask, tile_f, geo, yaws, (0, 0), half, sigma_px).max(axis=0)
        if s.max() <= -1.0:
            return out
        w = np.exp((s - s.max()) / self.temperature)
        # Offsets (du, dv) from the prior in tile pixels; the prior's heading as a tile-pixel direction.
        prior_uv = geo.uv_from_xy(q.prior_xy)
        along = geo.uv_from_xy(q.prior_xy + np.array([math.cos(q.prior_yaw_rad), math.sin(q.prior_yaw_rad)])) - prior_uv
        along /= np.hypot(*along)
        dv, du = np.mgrid[-half : half + 1, -half : half + 1]
        disc = du**2 + dv**2 <= half**2
        row = np.clip(np.round(du * along[0] + dv * along[1]).astype(int) + half, 0, 2 * half)  # in the disc
        row_max = np.zeros(2 * half + 1)
        np.maximum.at(row_max, row[disc], w[disc])
        win = np.where(disc, w / np.maximum(row_max[row], 1e-30), 1.0).astype(np.float32)
        u0, v0 = (int(c) - half for c in np.round(prior_uv))  # the window's corner on the tile
        a0, b0 = max(0, u0), max(0, v0)
        a1, b1 = min(geo.width, u0 + win.shape[1]), min(geo.height, v0 + win.shape[0])
        if a1 > a0 and b1 > b0:
            out[b0:b1, a0:a1] = win[b0 - v0 : b1 - v0, a0 - u0 : a1 - u0]
        return out

    def _probability(self, sc, half_c, centre_c, geo_c, geo):
        """Softmax of the best-over-headings coarse scores, on the tile grid, and a confidence.

        Confidence is a ratio test: how far the peak's NCC stands above the best score more than
        ``distinct_m`` away from it, mapped to [0, 1] by ``margin_scale`` (ambiguous matches along a
        featureless road have a second peak almost as high)."""
        s = sc.max(axis=0)
        p = np.exp((s - s.max()) / self.temperature)
        p /= p.sum()
        n = s.shape[0]
        iy, ix = np.unravel_index(int(np.argmax(s)), s.shape)
        r = max(1, int(round(self.distinct_m / geo_c.m_per_px)))
        yy, xx = np.mgrid[0:n, 0:n]
        far = (yy - iy) ** 2 + (xx - ix) ** 2 > r * r
        second = float(s[far].max()) if far.any() else -1.0
        conf = float(np.clip((s[iy, ix] - second) / self.margin_scale, 0.0, 1.0))
        full = np.zeros((geo_c.height, geo_c.width), np.float32)
        cu, cv = (geo_c.width - 1) / 2 + centre_c[0], (geo_c.height - 1) / 2 + centre_c[1]
        u0, v0 = int(round(cu)) - half_c, int(round(cv)) - half_c
        a0, b0 = max(0, u0), max(0, v0)
        a1, b1 = min(geo_c.width, u0 + n), min(geo_c.height, v0 + n)
        if a1 > a0 and b1 > b0:
            full[b0:b1, a0:a1] = p[b0 - v0 : b1 - v0, a0 - u0 : a1 - u0]
        prob = cv2.resize(full, (geo.width, geo.height), interpolation=cv2.INTER_LINEAR)
        total = prob.sum()
        return (prob / total if total > 0 else prob), conf
