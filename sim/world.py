"""The world builder: dresses a road network into a 2.5-D scene.

A :class:`World` is a ground-material raster (asphalt with wear, patches and cracks, lane markings,
stop lines, crosswalks, kerbs, sidewalks, parking strips and lots, grass, soil) plus solids standing
on it: buildings (vertical prisms), trees (trunk cylinder + canopy ellipsoid), poles and lamps, and
parked cars (two stacked prisms each). Parked cars are drawn twice: the set present when the ground
camera drives (in ``solids``) and the set the satellite saw at its capture time (``sat_cars``).

A world is a pure function of its spec (seed included): :func:`build_world`. It has a stated
extent and can be saved and reloaded (:meth:`World.save`, :func:`load_world`).
"""

from __future__ import annotations

import enum
import json
import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

import frames
from errors import CvloopError
from sim import draw
from sim import geometry2d as g2
from sim.materials import CAR_COLOURS, Mat
from sim.network import RoadNetwork, build_net_file, load_network, osm_source, read_osm_features
from sim.paths import cache_dir, private_tmp
from sim.spec import Style, WorldKind, WorldSpec, parse_world_spec

GROUND_M_PER_PX = 0.1  # material raster resolution [m/px]
MARGIN_M = 40.0  # world extent beyond the network's bounding box [m]


class SolidKind(enum.IntEnum):
    FACADE = 0  # building walls with windows; roof on top
    CAR_BODY = 1
    CAR_CABIN = 2
    PLAIN = 3


@dataclass
class Solids:
    """Struct-of-arrays of the scene's solids (world metres, colours 0..255 float32).

    Prisms: polygon ``verts[start[i]:start[i]+count[i]]`` (counter-clockwise) extruded from ``z0`` to
    ``z1``. Cylinders: rows (x, y, r, z0, z1). Ellipsoids: rows (x, y, z_centre, r_xy, r_z), coloured
    by season times ``ell_tint``.
    """

    verts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    start: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    count: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    z0: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    z1: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    colour: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    roof_colour: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    cyl: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    cyl_colour: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    ell: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    ell_tint: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))

    @property
    def n_prisms(self) -> int:
        return len(self.start)

    def prism(self, i: int) -> np.ndarray:
        return self.verts[self.start[i]:self.start[i] + self.count[i]]

    def prism_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding circles of the prisms: centres [P, 2], radii [P]."""
        if self.n_prisms == 0:
            return np.zeros((0, 2)), np.zeros(0)
        idx = np.repeat(np.arange(self.n_prisms), self.count)
        sums = np.zeros((self.n_prisms, 2))
        np.add.at(sums, idx, self.verts)
        centres = sums / self.count[:, None]
        d = np.linalg.norm(self.verts - centres[idx], axis=1)
        radii = np.zeros(self.n_prisms)
        np.maximum.at(radii, idx, d)
        return centres, radii

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


CAR_BODY_TOP_M = 0.95
CAR_CABIN_TOP_M = 1.45
_CABIN = (-0.06, 0.55, 0.9)  # cabin centre offset along the car, length and width (fractions of the car's)


def _rects(c: np.ndarray, t: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Counter-clockwise corners [N, 4, 2] of rectangles (centres, unit tangents, sizes)."""
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    hl, hw = (0.5 * length)[:, None], (0.5 * width)[:, None]
    return np.stack([c - t * hl - n * hw, c + t * hl - n * hw, c + t * hl + n * hw, c - t * hl + n * hw], axis=1)


def car_outlines(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body and cabin outlines [N, 4, 2] of cars given as rows (x, y, yaw, length, width) at their centres."""
    boxes = np.asarray(boxes, float).reshape(-1, 5)
    c, yaw, length, width = boxes[:, :2], boxes[:, 2], boxes[:, 3], boxes[:, 4]
    t = frames.heading_vector(yaw).reshape(-1, 2)
    off, fl, fw = _CABIN
    return _rects(c, t, length, width), _rects(c + t * (off * length)[:, None], t, fl * length, fw * width)


def car_solids(boxes: np.ndarray, colours: np.ndarray) -> "Solids":
    """Cars (rows x, y, yaw, length, width) as prisms, body and cabin interleaved, in one vectorised step."""
    body, cabin = car_outlines(boxes)
    n = len(body)
    verts = np.stack([body, cabin], axis=1).reshape(-1, 2)
    col = np.repeat(np.asarray(colours, np.float32).reshape(-1, 3), 2, axis=0)
    return Solids(verts=verts, start=np.arange(0, 8 * n, 4, dtype=np.int32), count=np.full(2 * n, 4, np.int32),
                  z0=np.tile(np.array([0.0, CAR_BODY_TOP_M], np.float32), n),
                  z1=np.tile(np.array([CAR_BODY_TOP_M, CAR_CABIN_TOP_M], np.float32), n), colour=col, roof_colour=col,
                  kind=np.tile(np.array([SolidKind.CAR_BODY, SolidKind.CAR_CABIN], np.int8), n))


class SolidsBuilder:
    def __init__(self) -> None:
        self.polys: list[np.ndarray] = []
        self.pz: list[tuple[float, float]] = []
        self.pcol: list[np.ndarray] = []
        self.proof: list[np.ndarray] = []
        self.pkind: list[int] = []
        self.cyl: list[tuple] = []
        self.cyl_col: list[np.ndarray] = []
        self.ell: list[tuple] = []
        self.ell_tint: list[np.ndarray] = []

    def prism(self, poly, z0, z1, colour, kind: SolidKind, roof=None) -> None:
        self.polys.append(np.asarray(poly, float))
        self.pz.append((z0, z1))
        self.pcol.append(np.asarray(colour, np.float32))
        self.proof.append(np.asarray(colour if roof is None else roof, np.float32))
        self.pkind.append(int(kind))

    def car(self, centre, yaw, length, width, colour) -> None:
        body, cabin = car_outlines(np.array([[centre[0], centre[1], yaw, length, width]]))
        self.prism(body[0], 0.0, CAR_BODY_TOP_M, colour, SolidKind.CAR_BODY)
        self.prism(cabin[0], CAR_BODY_TOP_M, CAR_CABIN_TOP_M, colour, SolidKind.CAR_CABIN)

    def build(self) -> Solids:
        count = np.array([len(p) for p in self.polys], np.int32)
        start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int32) if len(count) else np.zeros(0, np.int32)
        return Solids(
            verts=np.concatenate(self.polys) if self.polys else np.zeros((0, 2)),
            start=start,
            count=count,
            z0=np.array([z[0] for z in self.pz], np.float32),
            z1=np.array([z[1] for z in self.pz], np.float32),
            colour=np.array(self.pcol, np.float32).reshape(-1, 3),
            roof_colour=np.array(self.proof, np.float32).reshape(-1, 3),
            kind=np.array(self.pkind, np.int8),
            cyl=np.array(self.cyl, float).reshape(-1, 5),
            cyl_colour=np.array(self.cyl_col, np.float32).reshape(-1, 3),
            ell=np.array(self.ell, float).reshape(-1, 5),
            ell_tint=np.array(self.ell_tint, np.float32).reshape(-1, 3),
        )


@dataclass
class World:
    """A built world. ``raster`` georeferences ``mats`` (north-up, ``GROUND_M_PER_PX``)."""

    spec: WorldSpec
    extent: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]
    network: RoadNetwork
    raster: frames.TileGeoref
    mats: np.ndarray  # uint8 [H, W] material ids (sim.materials.Mat)
    solids: Solids  # ground-view time (parked cars included)
    sat_cars: np.ndarray  # [K, 5] (x, y, yaw, length, width) parked at the satellite's capture time
    sat_car_colour: np.ndarray  # [K, 3]
    net_xml: bytes = b""
    stats: dict = field(default_factory=dict)

    @property
    def size_m(self) -> tuple[float, float]:
        return self.extent[2] - self.extent[0], self.extent[3] - self.extent[1]

    def summary(self) -> dict:
        return {
            "spec": str(self.spec),
            "extent_m": list(self.extent),
            "size_m": list(self.size_m),
            "road_length_m": round(self.network.total_length_m, 1),
            **self.stats,
        }

    def save(self, path: str | Path) -> Path:
        """Save everything (rasters, solids, the SUMO network) into one .npz (uncompressed, fast)."""
        path = Path(path)
        meta = {
            "spec": str(self.spec),
            "extent": list(self.extent),
            "raster": self.raster.to_dict(),
            "stats": self.stats,
            "version": 1,
        }
        arrays = {f"solids_{k}": v for k, v in self.solids.arrays().items()}
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(
            tmp,
            meta=np.frombuffer(json.dumps(meta).encode(), np.uint8),
            mats=self.mats,
            sat_cars=self.sat_cars,
            sat_car_colour=self.sat_car_colour,
            net_xml=np.frombuffer(self.net_xml, np.uint8),
            **arrays,
        )
        tmp.replace(path)
        return path


def load_world(path: str | Path) -> World:
    """Reload a world saved with :meth:`World.save` (the SUMO network is written back to the cache)."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
        meta = json.loads(bytes(z["meta"]).decode())
    except (OSError, ValueError, KeyError) as exc:
        raise CvloopError(f"cannot load world {path}: {exc}") from None
    spec = parse_world_spec(meta["spec"]) if not meta["spec"].startswith("osm:") else _osm_spec_unchecked(meta["spec"])
    net_xml = bytes(z["net_xml"])
    # zlib.crc32, not hash(): hash() of bytes is salted per process, which made every load a new entry.
    net_file = cache_dir("nets", f"loaded-{spec.kind.value}-{zlib.crc32(net_xml):08x}-{len(net_xml)}") / "net.net.xml"
    if not net_file.exists():
        tmp = private_tmp(net_file)
        tmp.write_bytes(net_xml)
        os.replace(tmp, net_file)
    r = meta["raster"]
    solids = Solids(**{k: z[f"solids_{k}"] for k in Solids.__dataclass_fields__})
    return World(
        spec,
        tuple(meta["extent"]),
        load_network(net_file),
        frames.TileGeoref(tuple(r["center_xy_m"]), r["m_per_px"], r["width"], r["height"]),
        z["mats"],
        solids,
        z["sat_cars"],
        z["sat_car_colour"],
        net_xml,
        meta["stats"],
    )


def _osm_spec_unchecked(text: str) -> WorldSpec:
    """An OSM spec whose file may be gone (the saved world does not need it)."""
    from sim.spec import WorldSpec as WS

    opts = dict(kv.split("=", 1) for kv in text.split(":", 1)[1].split(","))
    return WS(WorldKind.OSM, tuple(sorted(opts.items())))


# ----------------------------------------------------------------------------------------------
# Builder


@dataclass(frozen=True)
class _StyleParams:
    sidewalk_m: tuple[float, float]
    setback_m: tuple[float, float]
    frontage_m: tuple[float, float]
    depth_m: tuple[float, float]
    gap_m: tuple[float, float]
    floors: tuple[float, float]  # lognormal median, sigma
    lot_prob: float
    yard_tree_per_ha: float
    building_prob: float
    rows: int  # rows of buildings behind each street


_STYLES = {
    Style.URBAN: _StyleParams((2.5, 4.0), (0.3, 1.5), (10, 28), (12, 22), (0.0, 1.5), (4.5, 0.5), 0.12, 6.0, 0.95, 2),
    Style.SUBURBAN: _StyleParams((1.8, 2.5), (4.0, 8.0), (9, 14), (8, 12), (4.0, 10.0), (1.6, 0.3), 0.06, 25.0, 0.8, 1),
    Style.RURAL: _StyleParams(
        (0.0, 0.0), (10.0, 25.0), (10, 25), (8, 18), (30.0, 90.0), (1.3, 0.3), 0.02, 15.0, 0.25, 1
    ),
}

FACADE_COLOURS = np.array(
    [
        (180, 160, 140),
        (200, 190, 170),
        (150, 120, 100),
        (120, 120, 125),
        (210, 205, 195),
        (170, 90, 70),
        (140, 150, 160),
        (225, 215, 190),
    ],
    np.float32,
)
ROOF_COLOURS = np.array(
    [(120, 120, 118), (90, 90, 92), (150, 80, 60), (160, 160, 155), (70, 72, 80), (180, 175, 165), (110, 60, 50)],
    np.float32,
)


class _Painter:
    """Draws into the material raster with world coordinates."""

    def __init__(self, raster: frames.TileGeoref) -> None:
        self.raster = raster
        self.mats = np.full((raster.height, raster.width), int(Mat.SOIL), np.uint8)
        self.scale = 1.0 / raster.m_per_px

    def px(self, xy) -> np.ndarray:
        return draw.px(self.raster.A_uv_from_xy, xy)

    def line(self, poly, width_m: float, mat: Mat) -> None:
        t = max(1, int(round(width_m * self.scale)))
        cv2.polylines(self.mats, [self.px(poly)], False, int(mat), t, cv2.LINE_8, draw.SHIFT)

    def poly(self, poly, mat: Mat) -> None:
        draw.fill_polygon(self.mats, self.raster.A_uv_from_xy, poly, int(mat), self.raster.m_per_px)


def _style_heights(style: Style):
    p = _STYLES[style]

    def draw(rng: np.random.Generator) -> float:
        floors = max(1.0, rng.lognormal(np.log(p.floors[0]), p.floors[1]))
        return float(np.clip(3.1 * floors + rng.uniform(0.5, 2.0), 3.5, 80.0))

    return draw


def _dress_roads(net: RoadNetwork, paint: _Painter, rng: np.random.Generator, style: Style, parking_frac: float):
    """Sidewalks, kerbs, asphalt, wear, markings. Returns per-edge outer boundaries and parking flags."""
    p = _STYLES[style]
    road_ids = sorted({tuple(sorted((e.from_node, e.to_node))) for e in net.edges.values()})
    road_rng = {rid: np.random.default_rng([int(rng.integers(2**31)), i]) for i, rid in enumerate(road_ids)}
    info = {}
    for e in net.edges.values():
        r = road_rng[tuple(sorted((e.from_node, e.to_node)))]
        sw = float(r.uniform(*p.sidewalk_m))
        park = bool(r.random() < parking_frac) and style is not Style.RURAL
        info[e.id] = {"sidewalk_m": sw, "parking": park, "trees": float(r.random())}
    # 1. sidewalks, 2. kerbs, 3. asphalt, layered so later layers win.
    for e in net.edges.values():
        sw, park = info[e.id]["sidewalk_m"], info[e.id]["parking"]
        right = e.lanes[0]
        strip = 2.3 if park else 0.0
        for lane in e.lanes:
            if sw > 0:
                paint.line(lane.shape, lane.width_m + 2 * (sw + strip + 0.25), Mat.SIDEWALK)
        if sw > 0:
            paint.line(
                g2.offset_polyline(right.shape, -(right.width_m / 2 + strip / 2)),
                right.width_m / 2 + strip + 0.5,
                Mat.KERB,
            )
            paint.line(e.lanes[-1].shape, e.lanes[-1].width_m + 0.5, Mat.KERB)
    for j in net.junctions:
        if len(j.shape) >= 3:
            paint.line(np.vstack([j.shape, j.shape[:1]]), 1.0, Mat.KERB)
    for e in net.edges.values():
        for lane in e.lanes:
            paint.line(lane.shape, lane.width_m, Mat.ASPHALT)
        if info[e.id]["parking"]:
            right = e.lanes[0]
            paint.line(g2.offset_polyline(right.shape, -(right.width_m / 2 + 1.15)), 2.3, Mat.ASPHALT)
    for lane in net.internal_lanes:
        paint.line(lane.shape, lane.width_m, Mat.ASPHALT)
    for j in net.junctions:
        if len(j.shape) >= 3:
            paint.poly(j.shape, Mat.ASPHALT)
    # Wear: patches and cracks.
    for e in net.edges.values():
        for lane in e.lanes:
            length = g2.polyline_length(lane.shape)
            for _ in range(rng.poisson(length / 40.0)):
                c, t = g2.point_at(lane.shape, rng.uniform(0, length))
                c = c + np.array([-t[1], t[0]]) * rng.uniform(-1, 1) * lane.width_m * 0.3
                rect = g2.oriented_rect(c, t, rng.uniform(1.0, 6.0), rng.uniform(0.6, lane.width_m * 0.8))
                paint.poly(rect, Mat.PATCH)
            for _ in range(rng.poisson(length / 25.0)):
                c, t = g2.point_at(lane.shape, rng.uniform(0, length))
                n = rng.integers(3, 7)
                steps = rng.normal(0, 0.6, (n, 2)) + t * rng.uniform(0.2, 0.8)
                crack = c + np.cumsum(steps, axis=0) + np.array([-t[1], t[0]]) * rng.uniform(-1.4, 1.4)
                paint.line(crack, 0.08, Mat.CRACK)
    # Markings.
    for e in net.edges.values():
        _mark_edge(e, net, paint, info[e.id]["parking"], style)
    return info


def _dashes(poly: np.ndarray, dash: float, gap: float, start: float = 1.0, end_trim: float = 1.0):
    total = g2.polyline_length(poly)
    s = start
    while s + dash < total - end_trim:
        pts, _, _ = g2.resample(poly, 0.5, s, s + dash)
        if len(pts) >= 2:
            yield pts
        s += dash + gap


def _mark_edge(e, net: RoadNetwork, paint: _Painter, parking: bool, style: Style) -> None:
    junction_deg = {j.id: j.n_edges for j in net.junctions}
    for lane in e.lanes:
        w = lane.width_m
        if lane.index == 0:
            if not parking:
                paint.line(g2.offset_polyline(lane.shape, -(w / 2 - 0.25)), 0.15, Mat.WHITE)
        else:
            for d in _dashes(g2.offset_polyline(lane.shape, -w / 2), 3.0, 6.0):
                paint.line(d, 0.15, Mat.WHITE)
        if lane.index == len(e.lanes) - 1:
            left = g2.offset_polyline(lane.shape, w / 2)
            if e.has_opposite:
                if len(e.lanes) > 1 or style is Style.RURAL:
                    paint.line(g2.offset_polyline(lane.shape, w / 2 - 0.12), 0.12, Mat.YELLOW)
                else:
                    for d in _dashes(left, 3.0, 4.0):
                        paint.line(d, 0.12, Mat.WHITE)
            else:
                paint.line(g2.offset_polyline(lane.shape, w / 2 - 0.25), 0.15, Mat.WHITE)
        length = g2.polyline_length(lane.shape)
        if length < 20.0:
            continue
        for node, at_end in ((e.to_node, True), (e.from_node, False)):
            if junction_deg.get(node, 0) < 5:
                continue
            s_line = length - 4.5 if at_end else None
            if s_line is not None:  # stop line across the lane
                c, t = g2.point_at(lane.shape, s_line)
                n = np.array([-t[1], t[0]])
                paint.line(np.array([c - n * w / 2, c + n * w / 2]), 0.4, Mat.WHITE)
            if style is not Style.RURAL:  # zebra crosswalk next to the junction
                s0 = length - 3.6 if at_end else 0.6
                c, t = g2.point_at(lane.shape, s0 + 1.5)
                n = np.array([-t[1], t[0]])
                for k in np.arange(-w / 2 + 0.25, w / 2 - 0.2, 1.0):
                    p0 = c + n * (k + 0.25)
                    paint.line(np.array([p0 - t * 1.4, p0 + t * 1.4]), 0.5, Mat.WHITE)


def _occupancy(mats: np.ndarray, factor: int = 5) -> np.ndarray:
    """Coarse (0.5 m) mask of paved / built cells that buildings must not cover."""
    small = mats[::factor, ::factor]
    occ = np.isin(
        small, [Mat.ASPHALT, Mat.PATCH, Mat.CRACK, Mat.SIDEWALK, Mat.KERB, Mat.WHITE, Mat.YELLOW, Mat.PARKING]
    ).astype(np.uint8)
    return cv2.dilate(occ, np.ones((3, 3), np.uint8))


class _Occ:
    """Placement checks on a coarse occupancy grid in world coordinates."""

    def __init__(self, raster: frames.TileGeoref, occ: np.ndarray, factor: int) -> None:
        self.occ = occ
        self.geo = frames.TileGeoref(raster.center_xy, raster.m_per_px * factor, occ.shape[1], occ.shape[0])

    def _mask(self, poly):
        uv = self.geo.uv_from_xy(poly)
        lo = np.floor(uv.min(axis=0)).astype(int) - 1
        hi = np.ceil(uv.max(axis=0)).astype(int) + 2
        if lo[0] < 0 or lo[1] < 0 or hi[0] > self.occ.shape[1] or hi[1] > self.occ.shape[0]:
            return None, None
        m = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillConvexPoly(m, np.round((uv - lo) * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        return m, (slice(lo[1], hi[1]), slice(lo[0], hi[0]))

    def free(self, poly) -> bool:
        m, sl = self._mask(poly)
        return m is not None and not np.any(self.occ[sl] & m)

    def take(self, poly) -> None:
        m, sl = self._mask(poly)
        if m is not None:
            self.occ[sl] |= m


def _place_along_roads(
    net,
    info,
    occ: _Occ,
    rng,
    style: Style,
    heights,
    sb: SolidsBuilder,
    paint: _Painter,
    sat_cars: list,
    trees_frac: float,
    counts: dict,
    synthesise: bool = True,
) -> None:
    """Lamps and parked cars along every edge's right side; with ``synthesise`` also street trees,
    buildings and parking lots (OSM worlds take buildings and trees from the file instead)."""
    p = _STYLES[style]
    for e in sorted(net.edges.values(), key=lambda e: e.id):
        right = e.lanes[0]
        inf = info[e.id]
        strip = 2.3 if inf["parking"] else 0.0
        kerb_off = right.width_m / 2 + strip + 0.25  # lane centre -> kerb [m]
        outer = g2.offset_polyline(right.shape, -(kerb_off + inf["sidewalk_m"]))
        length = g2.polyline_length(outer)
        if length < 8.0:
            continue
        if inf["parking"]:
            _parked_cars(right, rng, sb, sat_cars, counts)
        if inf["sidewalk_m"] > 0:
            _sidewalk_furniture(right, kerb_off, synthesise and inf["trees"] < trees_frac, rng, sb, counts)
        # Buildings and lots facing the street; dense styles get a second row behind the first.
        for row in range(p.rows if synthesise else 0):
            _frontage(outer, length, row * (p.depth_m[1] + 3.0), p, occ, rng, heights, sb, paint, sat_cars, counts,
                      lots=row == 0)


def _parked_cars(right, rng, sb: SolidsBuilder, sat_cars: list, counts: dict) -> None:
    """Parked cars on the strip right of lane ``right``, every 6 m, each place drawn twice (ground time and
    satellite time)."""
    strip_line = g2.offset_polyline(right.shape, -(right.width_m / 2 + 1.15))
    pts, tans, _ = g2.resample(strip_line, 6.0, 6.0, g2.polyline_length(strip_line) - 6.0)
    for c, t in zip(pts, tans):
        yaw = float(np.arctan2(t[1], t[0]))
        length_car, width_car = rng.uniform(4.0, 4.8), rng.uniform(1.7, 1.9)
        col = CAR_COLOURS[rng.integers(len(CAR_COLOURS))]
        if rng.random() < 0.65:
            sb.car(c, yaw, length_car, width_car, col)
            counts["parked_cars"] += 1
        if rng.random() < 0.65:
            sat_cars.append(((c[0], c[1], yaw, length_car, width_car), CAR_COLOURS[rng.integers(len(CAR_COLOURS))]))


def _sidewalk_furniture(right, kerb_off: float, trees: bool, rng, sb: SolidsBuilder, counts: dict) -> None:
    """Street trees (when ``trees``) and lamps in the sidewalk right of lane ``right``, near the kerb
    (``kerb_off`` [m] from the lane centre)."""
    kerb_line = g2.offset_polyline(right.shape, -(kerb_off + 0.8))
    if trees:
        pts, tans, _ = g2.resample(
            kerb_line, rng.uniform(8.0, 13.0), rng.uniform(3, 8), g2.polyline_length(kerb_line) - 5
        )
        for c in pts:
            if rng.random() < 0.85:
                _tree(sb, c + rng.normal(0, 0.2, 2), rng, street=True)
                counts["trees"] += 1
    lamp_line = g2.offset_polyline(right.shape, -(kerb_off + 0.35))
    pts, tans, _ = g2.resample(lamp_line, 32.0, rng.uniform(5, 20), g2.polyline_length(lamp_line) - 3)
    for c, t in zip(pts, tans):
        _lamp(sb, c, t, rng)
        counts["poles"] += 1


def _frontage(outer, length, extra_setback, p, occ, rng, heights, sb, paint, sat_cars, counts, lots: bool) -> None:
    """One row of buildings (and, in the first row, parking lots) along a street's outer boundary."""
    s = rng.uniform(0.0, 4.0)
    while s < length - 4.0:
        c, t = g2.point_at(outer, s)
        n_out = np.array([t[1], -t[0]])  # away from the road (right side)
        front = rng.uniform(*p.frontage_m)
        if s + front > length:
            break
        lot = lots and rng.random() < p.lot_prob
        depth = rng.uniform(25.0, 40.0) if lot else rng.uniform(*p.depth_m)
        setback = rng.uniform(*p.setback_m) + extra_setback
        placed = False
        for shrink in (1.0, 0.7, 0.5):
            d = depth * shrink
            centre = c + t * front / 2 + n_out * (setback + d / 2)
            rect = g2.oriented_rect(centre, t, front, d)
            if occ.free(rect):
                if lot:
                    _parking_lot(rect, centre, t, front, d, paint, sb, sat_cars, rng, counts)
                elif rng.random() < p.building_prob:
                    sb.prism(
                        rect,
                        0.0,
                        heights(rng),
                        FACADE_COLOURS[rng.integers(len(FACADE_COLOURS))],
                        SolidKind.FACADE,
                        ROOF_COLOURS[rng.integers(len(ROOF_COLOURS))],
                    )
                    paint.poly(rect, Mat.FOUNDATION)
                    counts["buildings"] += 1
                occ.take(rect)
                placed = True
                break
        s += front + rng.uniform(*p.gap_m) if placed else 3.0


def _tree(sb: SolidsBuilder, xy, rng, street: bool) -> None:
    r = rng.uniform(2.2, 3.6) if street else rng.uniform(2.5, 5.0)
    zc = rng.uniform(4.5, 6.5) if street else rng.uniform(5.0, 8.0)
    rz = r * rng.uniform(0.7, 1.0)
    trunk_top = zc - 0.5 * rz
    sb.cyl.append((xy[0], xy[1], rng.uniform(0.12, 0.25), 0.0, trunk_top))
    sb.cyl_col.append(np.array((80, 64, 50), np.float32) * rng.uniform(0.8, 1.2))
    sb.ell.append((xy[0], xy[1], zc, r, rz))
    sb.ell_tint.append(rng.uniform(0.8, 1.2, 3).astype(np.float32))


def _lamp(sb: SolidsBuilder, xy, tangent, rng) -> None:
    h = rng.uniform(6.5, 8.0)
    sb.cyl.append((xy[0], xy[1], 0.1, 0.0, h))
    sb.cyl_col.append(np.array((110, 112, 115), np.float32))
    # Lamp head: a flat box over the road.
    n_road = np.array([-tangent[1], tangent[0]])
    head = np.asarray(xy) + n_road * 1.0
    sb.prism(g2.oriented_rect(head, n_road, 1.4, 0.35), h - 0.2, h, (90, 92, 95), SolidKind.PLAIN)


def _parking_lot(rect, centre, t, front, depth, paint: _Painter, sb, sat_cars, rng, counts) -> None:
    paint.poly(rect, Mat.PARKING)
    n = np.array([t[1], -t[0]])  # from the road into the lot
    stall_w, stall_l = 2.6, 5.0
    rows = [centre - n * (depth / 2 - stall_l / 2 - 0.5), centre + n * (depth / 2 - stall_l / 2 - 0.5)]
    k = int((front - 1.0) // stall_w)
    for row_c in rows:
        for i in range(k):
            c = row_c + t * ((i - (k - 1) / 2) * stall_w)
            a = c + t * stall_w / 2  # the stall's dividing line
            paint.line(np.array([a - n * stall_l / 2, a + n * stall_l / 2]), 0.12, Mat.WHITE)
            yaw = float(np.arctan2(n[1], n[0]))
            if rng.random() < 0.55:
                sb.car(
                    c, yaw, rng.uniform(4.0, 4.8), rng.uniform(1.7, 1.9), CAR_COLOURS[rng.integers(len(CAR_COLOURS))]
                )
                counts["parked_cars"] += 1
            if rng.random() < 0.55:
                sat_cars.append(
                    (
                        (c[0], c[1], yaw, rng.uniform(4.0, 4.8), rng.uniform(1.7, 1.9)),
                        CAR_COLOURS[rng.integers(len(CAR_COLOURS))],
                    )
                )


def _fill_open_ground(paint: _Painter, occ: _Occ, rng, style: Style, sb, counts, trees: bool = True) -> None:
    """Background: grass / soil / dry-grass / gravel patches and (``trees``) yard or park trees."""
    from sim.materials import upsample_rows

    h, w = paint.mats.shape
    step = max(1, int(round(2.0 / paint.raster.m_per_px)))  # field sampled every 2 m
    ch, cw = h // step + 3, w // step + 3
    field_ = cv2.resize(
        rng.standard_normal((ch // 12 + 2, cw // 12 + 2)).astype(np.float32), (cw, ch), interpolation=cv2.INTER_CUBIC
    )
    field_ += 0.35 * cv2.resize(
        rng.standard_normal((ch // 3 + 2, cw // 3 + 2)).astype(np.float32), (cw, ch), interpolation=cv2.INTER_CUBIC
    )
    gravel = 0.9 if style is Style.URBAN else 99.0
    for r0 in range(0, h, 1024):
        r1 = min(h, r0 + 1024)
        f = upsample_rows(field_, step, r0, r1, w)
        m = paint.mats[r0:r1]
        bg = m == Mat.SOIL  # the canvas' initial value: nothing painted there
        base = np.where(
            f > gravel, Mat.GRAVEL, np.where(f > 0.6, Mat.SOIL, np.where(f < -0.9, Mat.DRY_GRASS, Mat.GRASS))
        )
        m[bg] = base[bg]
    # Yard / park trees on free ground.
    area_ha = (w * h) * paint.raster.m_per_px**2 / 1e4
    n = rng.poisson(_STYLES[style].yard_tree_per_ha * area_ha) if trees else 0
    for _ in range(n):
        uv = rng.uniform([0, 0], [occ.occ.shape[1], occ.occ.shape[0]])
        xy = occ.geo.xy_from_uv(uv)
        disc = xy + 2.0 * np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])
        if occ.free(disc):
            _tree(sb, xy, rng, street=False)
            occ.take(disc)
            counts["trees"] += 1


def _osm_objects(feats, sb: SolidsBuilder, paint: _Painter, occ: _Occ, rng, counts) -> None:
    for b in feats.buildings:
        sb.prism(
            b.footprint,
            0.0,
            b.height_m,
            FACADE_COLOURS[rng.integers(len(FACADE_COLOURS))],
            SolidKind.FACADE,
            ROOF_COLOURS[rng.integers(len(ROOF_COLOURS))],
        )
        paint.poly(b.footprint, Mat.FOUNDATION)
        occ.take(b.footprint)
        counts["buildings"] += 1
    for t in feats.trees:
        _tree(sb, t.xy, rng, street=False)
        counts["trees"] += 1


def build_world(spec: str | WorldSpec, progress=None) -> World:
    """Build the world of a spec: network, ground materials, solids. Pure function of the spec."""
    t0 = time.perf_counter()
    spec = parse_world_spec(spec)
    net_file = build_net_file(spec)
    net = load_network(net_file, what=str(spec))
    xmin, ymin, xmax, ymax = net.bbox
    extent = (xmin - MARGIN_M, ymin - MARGIN_M, xmax + MARGIN_M, ymax + MARGIN_M)
    # Sizes in multiples of 32 px, so that every 2x reduction (satellite map, pyramids) is exact.
    w = int(np.ceil((extent[2] - extent[0]) / GROUND_M_PER_PX / 32.0)) * 32
    h = int(np.ceil((extent[3] - extent[1]) / GROUND_M_PER_PX / 32.0)) * 32
    extent = (extent[0], extent[1], extent[0] + w * GROUND_M_PER_PX, extent[1] + h * GROUND_M_PER_PX)
    if w * h > 40000 * 40000:
        raise CvloopError(f"world {spec} is too large ({w * GROUND_M_PER_PX:.0f} x {h * GROUND_M_PER_PX:.0f} m)")
    raster = frames.TileGeoref(((extent[0] + extent[2]) / 2, (extent[1] + extent[3]) / 2), GROUND_M_PER_PX, w, h)
    rng = np.random.default_rng([spec.seed, 7])
    style = spec.style
    paint = _Painter(raster)
    counts = {"buildings": 0, "trees": 0, "poles": 0, "parked_cars": 0}
    info = _dress_roads(net, paint, np.random.default_rng([spec.seed, 1]), style, float(spec.get("parking")))
    factor = 5
    occ = _Occ(raster, _occupancy(paint.mats, factor), factor)
    sb = SolidsBuilder()
    sat_cars: list = []
    heights = _style_heights(style)
    if spec.kind is WorldKind.OSM:
        feats = read_osm_features(osm_source(spec), net_file, np.random.default_rng([spec.seed, 3]), heights)
        _osm_objects(feats, sb, paint, occ, np.random.default_rng([spec.seed, 4]), counts)
        counts["osm_skipped"] = dict(feats.skipped)
    synthesise = spec.kind is not WorldKind.OSM or bool(spec.get("fill"))
    _place_along_roads(
        net,
        info,
        occ,
        np.random.default_rng([spec.seed, 2]),
        style,
        heights,
        sb,
        paint,
        sat_cars,
        float(spec.get("trees")),
        counts,
        synthesise,
    )
    _fill_open_ground(paint, occ, np.random.default_rng([spec.seed, 5]), style, sb, counts, trees=synthesise)
    solids = sb.build()
    sat = np.array([c for c, _ in sat_cars], float).reshape(-1, 5)
    sat_col = np.array([col for _, col in sat_cars], np.float32).reshape(-1, 3)
    counts["build_s"] = round(time.perf_counter() - t0, 2)
    del rng
    return World(spec, extent, net, raster, paint.mats, solids, sat, sat_col, Path(net_file).read_bytes(), counts)
