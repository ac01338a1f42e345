"""The two sensors of one world: the ego's pinhole ground camera and the satellite.

* :class:`SatelliteCamera` bakes, once per capture, a north-up orthophoto of the world as seen at
  its capture time (sun and cast shadows, season, the parked cars of that time, exposure and
  colour shift, blur, sensor noise, JPEG artefacts); a tile of any size, scale and rotation is
  then one affine warp of that map.
* :class:`GroundCamera` renders a level pinhole image: sky, the ground plane through per-row
  bands of a texture pyramid (each band a remap; exact ground-plane geometry), then solids by
  per-column ray casting (:mod:`sim.raycast`), then the camera's pitch / roll as an exact
  homography of the level image, exposure and sensor noise. Traffic vehicles (from SUMO) are
  drawn in the ground view only.

Both use :mod:`frames` for every axis and angle convention.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import cv2
import numpy as np

import frames
from sim import draw, raycast
from sim import geometry2d as g2
from sim.materials import CANOPY_COLOUR, COARSE_STEP, colorize, grain_amplitudes, palette, periodic_noise, smooth_noise
from sim.world import CAR_CABIN_TOP_M, SolidKind, Solids, World, car_outlines, car_solids

SAT_M_PER_PX = 0.2  # resolution of the baked satellite map [m/px]
HAZE_RGB = np.array([200.0, 205.0, 212.0], np.float32)  # colour far objects and ground fade to
SEASONS = tuple(CANOPY_COLOUR)


def sun_vector(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector towards the sun; azimuth is compass (clockwise from north), like SUMO's angle."""
    yaw = frames.yaw_from_sumo_angle(azimuth_deg)
    el = math.radians(elevation_deg)
    return np.array([math.cos(el) * math.cos(yaw), math.cos(el) * math.sin(yaw), math.sin(el)])


@dataclass(frozen=True)
class GroundConditions:
    """When the ego drives: sun, season, exposure, sensor noise, camera tilt jitter."""

    sun_azimuth_deg: float = 220.0
    sun_elevation_deg: float = 38.0
    season: str = "summer"
    exposure: float = 1.0
    noise_sigma: float = 2.0  # [8-bit levels]
    tilt_sigma_deg: float = 0.3  # per-frame pitch and roll jitter (std) [deg]
    haze_m: float = 600.0
    max_range_m: float = 250.0

    def __post_init__(self):
        _check_common(self)


@dataclass(frozen=True)
class SatelliteCapture:
    """When the satellite looked: another sun, season, exposure, colour shift, optics and codec."""

    sun_azimuth_deg: float = 150.0
    sun_elevation_deg: float = 55.0
    season: str = "spring"
    exposure: float = 1.08
    colour_gain: tuple[float, float, float] = (1.04, 1.0, 0.93)
    blur_sigma_px: float = 0.7
    noise_sigma: float = 2.5
    jpeg_quality: int = 70
    m_per_px: float = SAT_M_PER_PX

    def __post_init__(self):
        _check_common(self)
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality={self.jpeg_quality} must be within [1, 100]")


def _check_common(c) -> None:
    from errors import CvloopError

    if c.season not in SEASONS:
        raise CvloopError(f"season={c.season!r} is not one of {list(SEASONS)}")
    if not 5.0 <= c.sun_elevation_deg <= 90.0:
        raise CvloopError(f"sun_elevation_deg={c.sun_elevation_deg} must be within [5, 90]")


# ----------------------------------------------------------------------------------------------
# Shadows


def remap_window(src: np.ndarray, mu: np.ndarray, mv: np.ndarray, border_value) -> np.ndarray:
    """``cv2.remap(src, mu, mv, INTER_LINEAR, BORDER_CONSTANT, border_value)``, pixel for pixel, on the window of
    ``src`` the maps reach (their bounding box, 2 px wider, within ``src``) with the maps shifted to it.

    On a texture of over 2**31 bytes (a large world's finest level, e.g. 25 000 x 31 000 px RGB) OpenCV's remap
    read outside the array and the process died (SIGSEGV; 32-bit source offsets overflow there); the window is a
    few hundred pixels on a side. The shift is by whole pixels, exact in float32 for these maps, so the
    output is the full remap's; maps that miss the source wholly give the border value everywhere."""
    h, w = src.shape[:2]
    lo_u, hi_u, lo_v, hi_v = float(mu.min()), float(mu.max()), float(mv.min()), float(mv.max())  # NaN: whole extent
    u0 = max(int(math.floor(lo_u)) - 2, 0) if np.isfinite(lo_u) else 0
    v0 = max(int(math.floor(lo_v)) - 2, 0) if np.isfinite(lo_v) else 0
    u1 = min(int(math.ceil(hi_u)) + 3, w) if np.isfinite(hi_u) else w
    v1 = min(int(math.ceil(hi_v)) + 3, h) if np.isfinite(hi_v) else h
    if u0 >= u1 or v0 >= v1:  # the maps miss the source: every output pixel is the border's
        out = np.empty(mu.shape + src.shape[2:], src.dtype)
        out[...] = np.asarray(border_value, src.dtype)[:src.shape[2]] if src.ndim == 3 else border_value[0]
        return out
    return cv2.remap(src[v0:v1, u0:u1], mu - np.float32(u0), mv - np.float32(v0), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)


def shadow_mask(solids: Solids, geo: frames.TileGeoref, sun: np.ndarray, cars: np.ndarray | None = None,
                darkness: int = 110, include_cars: bool = True) -> np.ndarray:
    """uint8 [H, W] lighting factor of the ground (255 lit, ``darkness`` in shadow) on raster ``geo``."""
    mask = np.full((geo.height, geo.width), 255, np.uint8)
    sh = draw.SHIFT
    sc = float(1 << sh)
    A = geo.A_uv_from_xy
    el = math.asin(max(sun[2], 1e-3))
    horiz = -np.array([sun[0], sun[1]]) / max(math.hypot(sun[0], sun[1]), 1e-9)  # shadow direction
    per_m = horiz / math.tan(el)  # ground offset of a point per metre of height

    def px(xy):
        return draw.px(A, xy)

    def prism(poly, z1):
        d = per_m * z1
        p0, p1 = px(poly), px(poly + d)
        for k in range(len(poly)):
            k2 = (k + 1) % len(poly)
            cv2.fillConvexPoly(mask, np.array([p0[k], p0[k2], p1[k2], p1[k]]), darkness, cv2.LINE_8, sh)
        cv2.fillPoly(mask, [p1], darkness, cv2.LINE_8, sh)

    for i in range(solids.n_prisms):
        if not include_cars and solids.kind[i] in (SolidKind.CAR_BODY, SolidKind.CAR_CABIN):
            continue
        prism(solids.prism(i), float(solids.z1[i]))
    if cars is not None and len(cars):
        for body in car_outlines(cars)[0]:
            prism(body, CAR_CABIN_TOP_M)
    m_px = 1.0 / geo.m_per_px
    for x, y, r, _z0, z1 in solids.cyl:
        a, b = px([(x, y)])[0], px([np.array([x, y]) + per_m * z1])[0]
        cv2.line(mask, tuple(a), tuple(b), darkness, max(1, int(round(2 * r * m_px))), cv2.LINE_8, sh)
    ang = -math.degrees(math.atan2(horiz[1], horiz[0]))  # image angle of the shadow direction
    for x, y, zc, rxy, rz in solids.ell:
        c = px([np.array([x, y]) + per_m * zc])[0]
        along = math.sqrt((rxy * math.sin(el)) ** 2 + (rz * math.cos(el)) ** 2) / max(math.sin(el), 1e-3)
        axes = (int(round(along * m_px * sc)), int(round(rxy * m_px * sc)))
        cv2.ellipse(mask, (int(c[0]), int(c[1])), axes, ang, 0, 360, darkness, -1, cv2.LINE_8, sh)
    return mask


def _noise_fields(world: World):
    """The ground surface's own texture (grain and wear): a property of the world, the same for both
    sensors (only light, season, optics and noise differ between the captures)."""
    rng = np.random.default_rng([world.spec.seed, 11])
    h, w = world.mats.shape
    fine = periodic_noise(rng, 1024)
    coarse = smooth_noise(rng, (h // COARSE_STEP + 2, w // COARSE_STEP + 2), 6.0)
    return fine, coarse


# ----------------------------------------------------------------------------------------------
# Satellite


class SatelliteCamera:
    """Orthographic capture of a world at one capture time; :meth:`tile` cuts tiles from it."""

    def __init__(self, world: World, capture: SatelliteCapture = SatelliteCapture()) -> None:
        self.world = world
        self.capture = capture
        self.map_georef, self.map = self._bake()
        self._pyramid = [self.map]

    def _bake(self) -> tuple[frames.TileGeoref, np.ndarray]:
        w, cap = self.world, self.capture
        scale = w.raster.m_per_px / cap.m_per_px
        fine, coarse = _noise_fields(w)
        img = colorize(w.mats, palette(cap.season), grain_amplitudes(), fine, coarse, out_scale=scale)
        geo = frames.TileGeoref(w.raster.center_xy, cap.m_per_px, img.shape[1], img.shape[0])
        sun = sun_vector(cap.sun_azimuth_deg, cap.sun_elevation_deg)
        lit = shadow_mask(w.solids, geo, sun, cars=w.sat_cars, include_cars=False)
        lit = cv2.GaussianBlur(lit, (3, 3), 0.8)
        img = cv2.multiply(img, cv2.cvtColor(lit, cv2.COLOR_GRAY2RGB), scale=1.0 / 255.0)
        del lit
        self._paint_tops(img, geo, sun)
        gain = cap.exposure * np.array(cap.colour_gain, np.float32)
        img = cv2.transform(img, np.diag(gain).astype(np.float32))
        if cap.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), cap.blur_sigma_px)
        if cap.noise_sigma > 0:
            rng = np.random.default_rng([w.spec.seed, 12])
            for r0 in range(0, img.shape[0], 512):
                rows = img[r0:r0 + 512]
                n = rng.standard_normal(rows.shape[:2], dtype=np.float32)[..., None] * cap.noise_sigma
                rows[:] = np.clip(rows + n, 0, 255).astype(np.uint8)
        ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, cap.jpeg_quality])
        img = cv2.imdecode(enc, cv2.IMREAD_COLOR)
        return geo, img

    def _paint_tops(self, img: np.ndarray, geo: frames.TileGeoref, sun: np.ndarray) -> None:
        """Roofs, car roofs, lamp heads and canopies, lowest first (an ordered top-down fill)."""

        s = self.world.solids
        sh = draw.SHIFT
        sc = float(1 << sh)
        A = geo.A_uv_from_xy
        m_px = 1.0 / geo.m_per_px

        def px(xy):
            return draw.px(A, xy)

        def fill(poly, colour):
            draw.fill_polygon(img, A, poly, colour, geo.m_per_px, line_type=cv2.LINE_AA)

        rng = np.random.default_rng([self.world.spec.seed, 13])
        items = []  # (top height, callable)
        for i in range(s.n_prisms):
            if s.kind[i] in (SolidKind.CAR_BODY, SolidKind.CAR_CABIN):
                continue  # ground-time parked cars are not in the satellite image
            items.append((float(s.z1[i]), "prism", i))
        for k in range(len(self.world.sat_cars)):
            items.append((1.45, "car", k))
        for q in range(len(s.ell)):
            items.append((float(s.ell[q, 2] + s.ell[q, 4]), "ell", q))
        items.sort(key=lambda it: it[0])
        canopy = CANOPY_COLOUR[self.capture.season]
        sun_h = np.array([sun[0], sun[1]])
        for _z, what, i in items:
            if what == "prism":
                poly = s.prism(i)
                col = tuple(float(c) for c in s.roof_colour[i])
                if s.kind[i] == SolidKind.FACADE and len(poly) == 4 and s.z1[i] < 10.0:
                    _gable(poly, col, sun_h, fill, px, img)
                else:
                    if s.kind[i] == SolidKind.FACADE:  # parapet: a lighter rim inside the footprint
                        fill(poly, tuple(min(255.0, c * 1.25) for c in col))
                        fill(g2.offset_polygon(poly, 0.45), col)
                        _roof_boxes(poly, col, rng, fill)
                    else:
                        fill(poly, col)
            elif what == "car":
                _car_top(fill, self.world.sat_cars[i], tuple(float(c) for c in self.world.sat_car_colour[i]))
            else:
                base = np.array(canopy, np.float32) * s.ell_tint[i]
                _canopy_top(img, px, s.ell[i], base, sun_h, int(round(s.ell[i, 3] * m_px * sc)), rng)

    def _level(self, m_per_px: float) -> tuple[np.ndarray, frames.TileGeoref]:
        level = 0
        while m_per_px > 1.5 * self.map_georef.m_per_px * (2 ** level) and level < 4:
            level += 1
        while len(self._pyramid) <= level:
            self._pyramid.append(cv2.pyrDown(self._pyramid[-1]))
        img = self._pyramid[level]
        # cv2.pyrDown centres output pixel i on input pixel 2i: level pixel i is map pixel i * 2**level.
        g, k = self.map_georef, 2 ** level
        centre = g.xy_from_uv([(img.shape[1] - 1) / 2 * k, (img.shape[0] - 1) / 2 * k])
        return img, frames.TileGeoref((float(centre[0]), float(centre[1])), g.m_per_px * k, img.shape[1], img.shape[0])

    def tile(self, center_xy, size_px: int | tuple[int, int] = 512, m_per_px: float | None = None,
             rotation_rad: float = 0.0) -> tuple[np.ndarray, frames.TileGeoref]:
        """An RGB tile [h, w, 3] uint8 centred on ``center_xy`` [m] and its georeference."""
        w, h = (size_px, size_px) if np.isscalar(size_px) else size_px
        geo = frames.TileGeoref((float(center_xy[0]), float(center_xy[1])), float(m_per_px or self.capture.m_per_px),
                                int(w), int(h), float(rotation_rad))
        src, src_geo = self._level(geo.m_per_px)
        # tile uv = A_t xy; xy = inverse of the map's affine: M maps map pixels to tile pixels.
        A_t = np.vstack([geo.A_uv_from_xy, [0, 0, 1]])
        A_m = np.vstack([src_geo.A_uv_from_xy, [0, 0, 1]])
        M = (A_t @ np.linalg.inv(A_m))[:2]
        img = cv2.warpAffine(src, M, (geo.width, geo.height), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=(96, 96, 96))
        return img, geo


def _car_top(fill, box, col) -> None:
    """A parked car seen from above (``box`` = x, y, yaw, length, width): its body, the windows around the
    roof and the roof, in ``col``."""
    body, cabin = car_outlines(box)
    fill(body[0], col)
    fill(cabin[0], (50.0, 55.0, 65.0))  # windows around the roof
    roof = cabin[0].mean(axis=0) + 0.6 * (cabin[0] - cabin[0].mean(axis=0))
    fill(roof, col)


def _canopy_top(img, px, ell, base, sun_h, r: int, rng) -> None:
    """A tree canopy seen from above (``ell`` = x, y, z centre, r across, r up; ``r`` its radius in the fixed-point
    pixels of ``draw.SHIFT``): a disc in ``base`` colour, its sunlit side brighter, with leafy blotches."""
    sh = draw.SHIFT
    x, y, _zc, rxy, _rz = ell
    c = px([(x, y)])[0]
    cv2.circle(img, (int(c[0]), int(c[1])), r, tuple(float(v) for v in base * 0.8), -1, cv2.LINE_AA, sh)
    off = sun_h / max(np.linalg.norm(sun_h), 1e-9) * rxy * 0.3
    c2 = px([(x + off[0], y + off[1])])[0]
    cv2.circle(img, (int(c2[0]), int(c2[1])), int(r * 0.6), tuple(float(v) for v in base * 1.05), -1, cv2.LINE_AA, sh)
    for _ in range(6):
        d = rng.normal(0, rxy * 0.45, 2)
        cb = px([(x + d[0], y + d[1])])[0]
        shade = rng.uniform(0.65, 1.2)
        cv2.circle(img, (int(cb[0]), int(cb[1])), int(r * rng.uniform(0.15, 0.35)),
                   tuple(float(v) for v in base * shade), -1, cv2.LINE_AA, sh)


def _gable(poly, col, sun_h, fill, px, img) -> None:
    """A pitched roof: two halves along the long axis, the sun-facing half brighter, a ridge line.

    Drawn flat (the solid stays a prism for the ground camera); only the shading is a roof's."""
    e0, e1 = poly[1] - poly[0], poly[2] - poly[1]
    if np.linalg.norm(e0) < np.linalg.norm(e1):
        poly = np.roll(poly, -1, axis=0)
        e0 = poly[1] - poly[0]
    m0, m1 = (poly[0] + poly[3]) / 2, (poly[1] + poly[2]) / 2
    half_a = np.array([poly[0], poly[1], m1, m0])
    half_b = np.array([m0, m1, poly[2], poly[3]])
    n = np.array([-e0[1], e0[0]]) / max(np.linalg.norm(e0), 1e-9)  # points from half_a to half_b
    lit_b = float(np.dot(n, sun_h)) > 0
    for half, lit in ((half_a, not lit_b), (half_b, lit_b)):
        f = 1.15 if lit else 0.8
        fill(half, tuple(min(255.0, c * f) for c in col))
    cv2.line(img, tuple(px([m0])[0]), tuple(px([m1])[0]), tuple(min(255.0, c * 1.3) for c in col), 1, cv2.LINE_AA,
             draw.SHIFT)


def _roof_boxes(poly, col, rng, fill) -> None:
    """HVAC boxes and skylights on flat roofs."""
    c = poly.mean(axis=0)
    e = poly[1] - poly[0]
    size = np.linalg.norm(e)
    if size < 10.0:
        return
    t = e / size
    for _ in range(rng.integers(0, 4)):
        off = rng.uniform(-0.3, 0.3, 2) * size
        box = g2.oriented_rect(c + off, t, rng.uniform(1.0, 3.0), rng.uniform(1.0, 3.0))
        fill(box, tuple(min(255.0, v * rng.uniform(0.7, 1.4)) for v in col))


# ----------------------------------------------------------------------------------------------
# Ground camera


@dataclass
class GroundFrame:
    """One rendered ground image and what it was rendered with."""

    image: np.ndarray  # [H, W, 3] uint8 RGB
    xy: np.ndarray  # vehicle (geometric centre) position [m]
    yaw_rad: float
    mount: frames.CameraMount  # incl. this frame's pitch / roll
    intrinsics: frames.Intrinsics
    depth: np.ndarray | None = None  # [H, W] forward depth [m] (inf for sky)
    ids: np.ndarray | None = None  # [H, W] object ids (-1 ground / sky)

    def to_dict(self) -> dict:
        R, t = frames.T_world_from_cam(self.xy, self.yaw_rad, self.mount)
        return {"intrinsics": asdict(self.intrinsics), "K": self.intrinsics.K.tolist(),
                "vehicle_pose": {"x_m": float(self.xy[0]), "y_m": float(self.xy[1]), "yaw_rad": float(self.yaw_rad),
                                 "reference_point": "vehicle geometric centre, on the ground"},
                "mount": asdict(self.mount), "R_world_from_cam": R.tolist(), "t_world_from_cam_m": t.tolist()}


@dataclass
class TrafficBoxes:
    """Vehicles drawn in the ground view only: rows (x, y, yaw, length, width) at their centres."""

    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    colours: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))


class GroundCamera:
    """Pinhole camera on the ego vehicle (level rendering + exact tilt homography)."""

    def __init__(self, world: World, intrinsics: frames.Intrinsics | None = None,
                 mount: frames.CameraMount = frames.CameraMount(),
                 conditions: GroundConditions = GroundConditions(), max_tilt_deg: float = 2.0) -> None:
        self.world = world
        self.K = intrinsics or frames.Intrinsics.kitti_like()
        self.mount = mount
        self.cond = conditions
        self.sun = sun_vector(conditions.sun_azimuth_deg, conditions.sun_elevation_deg)
        self._texture()
        self._precompute(max_tilt_deg)
        s = world.solids
        self._p_centre, self._p_radius = s.prism_bounds()
        self._canopy = (np.array(CANOPY_COLOUR[conditions.season], np.float32) * s.ell_tint).astype(np.float32)
        self._haze = HAZE_RGB.astype(np.float64)

    def _texture(self) -> None:
        w = self.world
        fine, coarse = _noise_fields(w)
        lit = shadow_mask(w.solids, w.raster, self.sun, darkness=120)
        tex = colorize(w.mats, palette(self.cond.season), grain_amplitudes(), fine, coarse, shade=lit)
        del lit
        self.levels = [tex]
        for _ in range(4):
            self.levels.append(cv2.pyrDown(self.levels[-1]))

    def _precompute(self, max_tilt_deg: float) -> None:
        K, h = self.K, self.mount.height_m
        pad = int(math.ceil(max(K.fx, K.fy) * math.tan(math.radians(max_tilt_deg)))) + 2
        self.pad = pad
        W, H = K.width + 2 * pad, K.height + 2 * pad
        cx, cy = K.cx + pad, K.cy + pad
        self._level_size = (W, H)
        self._level_c = (cx, cy)
        v = np.arange(H, dtype=np.float64)
        u = np.arange(W, dtype=np.float64)
        # Sky: horizon to zenith gradient.
        m = (cy - v) / K.fy  # slope of the row's ray
        elev = np.degrees(np.arctan(m))
        f = np.clip(elev / 30.0, 0.0, 1.0)[:, None]
        horizon, zenith = np.array([215.0, 220.0, 228.0]), np.array([110.0, 150.0, 205.0])
        self._sky = np.broadcast_to((horizon * (1 - f) + zenith * f)[:, None, :], (H, W, 3)).astype(np.float32).copy()
        # Ground rows: forward depth z and left offset per pixel in the vehicle frame.
        g0 = int(math.floor(cy)) + 1
        while g0 < H and K.fy * h / (g0 - cy) > self.cond.max_range_m * 2:
            g0 += 1
        self._g0 = g0
        rows = v[g0:]
        z = K.fy * h / (rows - cy)
        left = -(u[None, :] - cx) / K.fx * z[:, None]
        self._fwd = (np.broadcast_to(z[:, None], left.shape) + self.mount.forward_m).astype(np.float32)
        self._left = (left + self.mount.left_m).astype(np.float32)
        dist = np.sqrt(z[:, None] ** 2 + left ** 2)
        mix = (1.0 - np.exp(-dist / self.cond.haze_m)).astype(np.float32)[..., None]
        self._ground_keep = np.repeat(1.0 - mix, 3, axis=2)  # ground = ground * keep + haze * mix
        self._ground_haze = (mix * HAZE_RGB).astype(np.float32)
        self._ground_depth = np.broadcast_to(z[:, None], left.shape).astype(np.float32)
        # Texture level per row: geometric mean of the lateral and depth footprint.
        foot = np.sqrt((z / K.fx) * (z * z / (K.fy * h)))
        lvl = np.clip(np.floor(np.log2(np.maximum(foot / self.world.raster.m_per_px, 1e-9))), 0, len(self.levels) - 1)
        self._bands = []
        r = 0
        while r < len(rows):
            r1 = r
            while r1 < len(rows) and lvl[r1] == lvl[r]:
                r1 += 1
            self._bands.append((r, r1, int(lvl[r])))
            r = r1
        self._noise = np.random.default_rng(99).standard_normal((H * 2 + 7, W, 3)).astype(np.float32)

    def _cull(self, xy, yaw, centres, radii):
        d = centres - np.asarray(xy)[None, :]
        dist = np.hypot(d[:, 0], d[:, 1])
        ang = np.abs(frames.wrap_pi(np.arctan2(d[:, 1], d[:, 0]) - yaw)) if len(d) else np.zeros(0)
        half = self.K.hfov_rad / 2 + math.radians(3.0)
        margin = np.arcsin(np.clip(radii / np.maximum(dist, 1e-6), 0, 1))
        keep = (dist < self.cond.max_range_m + radii) & ((ang < half + margin) | (dist < radii + 1.0))
        return np.nonzero(keep)[0]

    def render(self, xy, yaw_rad: float, traffic: TrafficBoxes | None = None, rng: np.random.Generator | None = None,
               mount: frames.CameraMount | None = None, with_depth: bool = False) -> GroundFrame:
        """Render the ground view of a vehicle at ``xy`` [m], ``yaw_rad``.

        ``rng`` draws this frame's pitch / roll jitter and sensor noise (none when ``None``); an
        explicit ``mount`` overrides the jitter. ``with_depth`` also returns depth and ids (in the
        output camera, nearest-neighbour warped).
        """
        xy = np.asarray(xy, dtype=float)
        if mount is None:
            mount = self.mount
            if rng is not None and self.cond.tilt_sigma_deg > 0:
                p, r = np.radians(rng.normal(0.0, self.cond.tilt_sigma_deg, 2))
                mount = replace(mount, pitch_rad=mount.pitch_rad + float(p), roll_rad=mount.roll_rad + float(r))
        W, H = self._level_size
        cx, cy = self._level_c
        img = self._sky.copy()
        depth = np.full((H, W), np.inf, np.float32)
        ids = np.full((H, W), -1, np.int32)
        self._ground(img, depth, xy, yaw_rad)
        self._solids(img, depth, ids, xy, yaw_rad, traffic)
        # Exact tilt: homography of the level image (padded by `pad` px) into the output camera.
        T = np.array([[1.0, 0.0, -self.pad], [0.0, 1.0, -self.pad], [0.0, 0.0, 1.0]])
        Hm = frames.H_tilted_from_level(self.K.K, mount) @ T
        out_size = (self.K.width, self.K.height)
        out = cv2.warpPerspective(img, Hm, out_size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out *= self.cond.exposure
        if rng is not None and self.cond.noise_sigma > 0:
            o = int(rng.integers(0, self._noise.shape[0] - self.K.height))
            out += self._noise[o:o + self.K.height, :self.K.width] * self.cond.noise_sigma
        frame = GroundFrame(np.clip(out, 0, 255).astype(np.uint8), xy, float(yaw_rad), mount, self.K)
        if with_depth:
            frame.depth = cv2.warpPerspective(depth, Hm, out_size, flags=cv2.INTER_NEAREST,
                                              borderMode=cv2.BORDER_REPLICATE)
            frame.ids = cv2.warpPerspective(ids.astype(np.float32), Hm, out_size, flags=cv2.INTER_NEAREST,
                                            borderMode=cv2.BORDER_REPLICATE).astype(np.int32)
        return frame

    def _ground(self, img, depth, xy, yaw) -> None:
        # Texture pixel of each ground pixel: uv = A (xy + R(yaw) (fwd, left)), an affine map of the
        # per-pixel (fwd, left) offsets; cv2.pyrDown centres output pixel i on input pixel 2i.
        c, s = math.cos(yaw), math.sin(yaw)
        A = self.world.raster.A_uv_from_xy
        M = A[:, :2] @ np.array([[c, -s], [s, c]])  # uv per (fwd, left)
        off = A[:, :2] @ np.asarray(xy, float) + A[:, 2]
        g0 = self._g0
        for r0, r1, lvl in self._bands:
            k = 0.5 ** lvl
            f, lt = self._fwd[r0:r1], self._left[r0:r1]
            mu = cv2.addWeighted(f, float(M[0, 0] * k), lt, float(M[0, 1] * k), float(off[0] * k))
            mv = cv2.addWeighted(f, float(M[1, 0] * k), lt, float(M[1, 1] * k), float(off[1] * k))
            band = remap_window(self.levels[lvl], mu, mv, (110, 100, 80))
            img[g0 + r0:g0 + r1] = band
        ground = img[g0:]
        ground *= self._ground_keep
        ground += self._ground_haze
        depth[g0:] = self._ground_depth

    def _solids(self, img, depth, ids, xy, yaw, traffic: TrafficBoxes | None) -> None:
        s = self.world.solids
        pk = self._cull(xy, yaw, self._p_centre, self._p_radius)
        ck = self._cull(xy, yaw, s.cyl[:, :2], s.cyl[:, 2]) if len(s.cyl) else np.zeros(0, np.int64)
        ek = self._cull(xy, yaw, s.ell[:, :2], s.ell[:, 3]) if len(s.ell) else np.zeros(0, np.int64)
        counts = s.count[pk]
        starts = s.start[pk]
        new_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32) if len(pk) else np.zeros(0, np.int32)
        gather = (np.repeat(starts - new_start, counts) + np.arange(counts.sum())).astype(np.int64)
        verts, z0, z1 = s.verts[gather], s.z0[pk], s.z1[pk]
        colour, roof, kind, pid = s.colour[pk], s.roof_colour[pk], s.kind[pk], pk.astype(np.int64)
        if traffic is not None and len(traffic.boxes):
            d = car_solids(traffic.boxes, traffic.colours)
            new_start = np.concatenate([new_start, d.start + len(verts)]).astype(np.int32)
            counts = np.concatenate([counts, d.count]).astype(np.int32)
            verts = np.concatenate([verts, d.verts])
            z0, z1 = np.concatenate([z0, d.z0]), np.concatenate([z1, d.z1])
            colour, roof = np.concatenate([colour, d.colour]), np.concatenate([roof, d.roof_colour])
            kind = np.concatenate([kind, d.kind])
            pid = np.concatenate([pid, 3_000_000 + np.arange(d.n_prisms)])
        cx, cy = self._level_c
        cam = xy + frames.rot2(yaw) @ np.array([self.mount.forward_m, self.mount.left_m])
        cyl, ell = s.cyl[ck], s.ell[ek]
        camera = (float(cam[0]), float(cam[1]), float(yaw), float(self.mount.height_m), float(self.K.fx),
                  float(self.K.fy), float(cx), float(cy))
        prisms = (np.ascontiguousarray(verts, np.float64), new_start.astype(np.int64), counts.astype(np.int64),
                  z0.astype(np.float64), z1.astype(np.float64), colour.astype(np.float64), roof.astype(np.float64),
                  kind.astype(np.int64), pid.astype(np.int64), self._column_ranges(verts, new_start, counts, cam, yaw))
        cylinders = (np.ascontiguousarray(cyl, np.float64), s.cyl_colour[ck].astype(np.float64),
                     (1_000_000 + ck).astype(np.int64), self._circle_ranges(cyl[:, :2], cyl[:, 2], cam, yaw))
        canopies = (np.ascontiguousarray(ell, np.float64), self._canopy[ek].astype(np.float64),
                    (2_000_000 + ek).astype(np.int64), self._circle_ranges(ell[:, :2], ell[:, 3], cam, yaw))
        light = (np.asarray(self.sun, np.float64), np.asarray(self._haze, np.float64), float(self.cond.haze_m))
        raycast.render_columns(img, depth, ids, camera, prisms, cylinders, canopies, light)

    def _columns_of(self, pts, cam, yaw) -> np.ndarray:
        """Level-image column of world points [N, 2]; points behind (or beside) the camera get +-inf."""
        d = (pts - cam) @ frames.rot2(yaw)  # vehicle axes: forward, left
        cx = self._level_c[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cx - self.K.fx * d[:, 1] / d[:, 0]
        u[d[:, 0] <= 0.05] = np.nan
        return u

    def _column_ranges(self, verts, start, count, cam, yaw) -> np.ndarray:
        """[P, 2] int column ranges of prisms (all columns when a vertex is not in front)."""
        W = self._level_size[0]
        if len(start) == 0:
            return np.zeros((0, 2), np.int64)
        u = self._columns_of(verts, cam, yaw)
        bad = np.isnan(u)
        lo = np.minimum.reduceat(np.where(bad, -np.inf, u), start)
        hi = np.maximum.reduceat(np.where(bad, np.inf, u), start)
        anybad = np.maximum.reduceat(bad.astype(np.int8), start) > 0
        lo[anybad], hi[anybad] = -1, W
        return np.column_stack([np.floor(np.clip(lo, -1, W)) - 1, np.ceil(np.clip(hi, -1, W)) + 1]).astype(np.int64)

    def _circle_ranges(self, centres, radii, cam, yaw) -> np.ndarray:
        """[N, 2] int column ranges of vertical cylinders (their bounding squares' corners)."""
        n = len(centres)
        if n == 0:
            return np.zeros((0, 2), np.int64)
        corners = (centres[:, None, :] + radii[:, None, None] * np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])).reshape(
            -1, 2
        )
        return self._column_ranges(corners, np.arange(0, 4 * n, 4), np.full(n, 4), cam, yaw)
