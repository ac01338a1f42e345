"""Road networks from three sources into one model: netgenerate, OpenStreetMap, highway-env layouts.

Each source ends as a SUMO ``.net.xml`` (SUMO drives on it), read back with sumolib into
:class:`RoadNetwork`, the geometry the world builder dresses. OSM files also yield building
footprints and trees (:class:`OsmFeatures`).
"""

from __future__ import annotations

import gzip
import os
import re
import subprocess
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import frames
from errors import NetworkBuildError
from sim.paths import cache_dir, private_tmp, sumo_binary, sumo_tool_env
from sim.spec import WorldKind, WorldSpec, parse_bbox


@dataclass
class Lane:
    id: str
    edge_id: str
    index: int  # 0 = rightmost, as in SUMO
    shape: np.ndarray  # [N, 2] centreline, world metres
    width_m: float


@dataclass
class Edge:
    id: str
    from_node: str
    to_node: str
    lanes: list[Lane]
    length_m: float
    speed_mps: float
    has_opposite: bool  # a reverse edge between the same nodes (two-way street)


@dataclass
class Junction:
    id: str
    type: str
    shape: np.ndarray  # [N, 2] polygon, may be empty
    n_edges: int


@dataclass
class RoadNetwork:
    """Drivable geometry of a SUMO network (internal junction lanes left out)."""

    net_file: Path
    edges: dict[str, Edge]
    junctions: list[Junction]
    bbox: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]
    internal_lanes: list[Lane] = field(default_factory=list)

    @property
    def lanes(self) -> list[Lane]:
        return [lane for e in self.edges.values() for lane in e.lanes]

    @property
    def total_length_m(self) -> float:
        return float(sum(e.length_m for e in self.edges.values()))


@dataclass
class Building:
    footprint: np.ndarray  # [N, 2] polygon, world metres, counter-clockwise
    height_m: float


@dataclass
class Tree:
    xy: np.ndarray  # [2]
    canopy_radius_m: float
    height_m: float


@dataclass
class OsmFeatures:
    buildings: list[Building] = field(default_factory=list)
    trees: list[Tree] = field(default_factory=list)
    # What the file had that could not be used as it is, by kind: buildings whose outline the file does not
    # close (a node or a member missing: cut by the extract's edge), courtyards (inner rings) filled, building
    # outlines replaced by their building:part pieces, tree-row stretches broken by missing nodes.
    skipped: dict = field(default_factory=lambda: {"buildings_incomplete": 0, "courtyards_filled": 0,
                                                   "outlines_replaced_by_parts": 0, "tree_row_gaps": 0})


def _run_tool(args: list[str], what: str) -> None:
    proc = subprocess.run(args, capture_output=True, text=True, env=sumo_tool_env())
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if "Error" in ln] or \
                (proc.stderr + proc.stdout).strip().splitlines()[-1:] or ["(no output)"]
        raise NetworkBuildError(f"{what} failed: {lines[0].strip()}")


# ----------------------------------------------------------------------------------------------
# Sources


def _netgenerate(spec: WorldSpec, out: Path) -> None:
    seed = spec.seed
    args = [sumo_binary("netgenerate"), "--seed", str(seed), "-L", str(spec.get("lanes")),
            "--no-turnarounds", "true", "--default.speed", "13.89"]
    if spec.get("lane_m") != 3.2:  # SUMO's own default otherwise, as every spec before the option was built
        args += ["--default.lanewidth", str(spec.get("lane_m"))]
    if spec.kind is WorldKind.GRID:
        p = spec.get("perturb_m")
        args += ["--grid", "--grid.number", str(spec.get("blocks") + 1), "--grid.length", str(spec.get("block_m")),
                 "-j", "traffic_light", "--perturb-x", str(p), "--perturb-y", str(p)]
    elif spec.kind is WorldKind.SPIDER:
        p = spec.get("perturb_m")
        args += ["--spider", "--spider.arm-number", str(spec.get("arms")), "--spider.circle-number",
                 str(spec.get("circles")), "--spider.space-radius", str(spec.get("radius_m")),
                 "--spider.omit-center", "-j", "priority", "--perturb-x", str(p), "--perturb-y", str(p)]
    else:
        args += ["--rand", "--rand.iterations", str(spec.get("iterations")), "--rand.min-distance",
                 str(spec.get("min_m")), "--rand.max-distance", str(spec.get("max_m")), "-j", "priority"]
        if spec.get("bidi") != 1.0:  # netgenerate's own default (every road two-way) otherwise
            args += ["--bidi-probability", str(spec.get("bidi"))]
    if spec.kind is not WorldKind.GRID or spec.get("bidi") == 1.0:
        _run_tool(args + ["-o", str(out)], "netgenerate")
        return
    raw = out.with_name(out.name + ".raw.net.xml")  # the two-way grid, then its one-way streets' reverse removed
    _run_tool(args + ["-o", str(raw)], "netgenerate")
    try:
        drops = _grid_one_way_drops(raw, spec)
        if drops:
            _run_tool([sumo_binary("netconvert"), "-s", str(raw), "-o", str(out), "--no-turnarounds", "true",
                       "--remove-edges.explicit", ",".join(drops)], "netconvert (one-way streets)")
        else:
            os.replace(raw, out)
    finally:
        raw.unlink(missing_ok=True)


# netgenerate's grid junctions: column letters (base 26, "A" = 0, one letter up to 26 columns and two from
# "AA" past that), row number
_GRID_NODE = re.compile(r"^([A-Z]+)(\d+)$")


def _grid_one_way_drops(net_file: Path, spec: WorldSpec) -> list[str]:
    """The edge ids to remove from a netgenerate grid so that a share 1 - ``bidi`` of its inner streets (whole
    columns and rows of junctions, drawn from the spec's seed) is one-way, neighbouring one-way streets of an axis
    running opposite ways, as a city's alternating one-way streets. The boundary ring stays two-way, so every
    junction still reaches every other: each one-way street runs from the ring to the ring."""
    import sumolib

    def grid_index(node_id: str) -> tuple[int, int]:
        m = _GRID_NODE.match(node_id)
        if m is None:
            raise NetworkBuildError(f"netgenerate grid junction {node_id!r}: not column letters and a row number")
        col = 0
        for ch in m.group(1):
            col = col * 26 + ord(ch) - ord("A")
        return col, int(m.group(2))

    n = spec.get("blocks")  # junctions 0 .. n along each axis; streets 1 .. n - 1 are the inner ones
    rng = np.random.default_rng([spec.seed, 7919])
    one_way = {axis: [i for i in range(1, n) if rng.random() >= spec.get("bidi")] for axis in ("col", "row")}
    ascending = {(axis, i): k % 2 == 0 for axis, streets in one_way.items() for k, i in enumerate(streets)}
    drops = []
    for edge in sumolib.net.readNet(str(net_file)).getEdges():
        (c0, r0), (c1, r1) = grid_index(edge.getFromNode().getID()), grid_index(edge.getToNode().getID())
        street, up = (("col", c0), r1 > r0) if c0 == c1 else (("row", r0), c1 > c0)
        if street in ascending and up != ascending[street]:
            drops.append(edge.getID())
    return drops


def osm_source(spec: WorldSpec) -> Path:
    """The OSM XML file an OSM world is built from: its file (a .pbf converted), cropped to the spec's
    ``bbox`` when it has one (:func:`crop_osm`)."""
    src = osm_xml_path(Path(spec.get("path")))
    bbox = spec.get("bbox")
    return crop_osm(src, parse_bbox(bbox)) if bbox else src


def crop_osm(src: Path, bbox: tuple[float, float, float, float]) -> Path:
    """``src`` cut to ``bbox`` (W, S, E, N) as a bounding-box extract is: the nodes inside, every way with a
    node inside (whole: its nodes outside stay referenced but absent, as in any extract), every relation
    with a kept member. Cached by content and box; an empty crop is an error naming the box."""
    import osmium

    w, s, e, n = bbox
    out = cache_dir("osm") / f"{src.stem}.{zlib.crc32(src.read_bytes()):08x}.{zlib.crc32(repr(bbox).encode()):08x}.osm"
    if out.exists():
        return out
    inside: set[int] = set()
    ways: set[int] = set()
    try:
        for obj in osmium.FileProcessor(str(src), osmium.osm.NODE | osmium.osm.WAY):
            if obj.is_node():
                if obj.location.valid() and w <= obj.location.lon <= e and s <= obj.location.lat <= n:
                    inside.add(obj.id)
            elif any(nd.ref in inside for nd in obj.nodes):
                ways.add(obj.id)
        if not inside:
            raise NetworkBuildError(f"bbox {list(bbox)} holds no node of {src}")
        tmp = private_tmp(out)
        tmp.unlink(missing_ok=True)
        with osmium.SimpleWriter(str(tmp)) as writer:
            for obj in osmium.FileProcessor(str(src)):
                if obj.is_node():
                    keep = obj.id in inside
                elif obj.is_way():
                    keep = obj.id in ways
                else:
                    keep = any((m.type == "n" and m.ref in inside) or (m.type == "w" and m.ref in ways)
                               for m in obj.members)
                if keep:
                    writer.add(obj)
    except RuntimeError as exc:
        raise NetworkBuildError(f"cannot read {src}: {exc}") from None
    os.replace(tmp, out)
    return out


def osm_xml_path(path: Path) -> Path:
    """netconvert reads .osm and .osm.gz; a .osm.pbf is converted to .osm first (with osmium)."""
    if not str(path).lower().endswith(".pbf"):
        return path
    import osmium

    out = cache_dir("osm") / (path.name[:-4] + f".{zlib.crc32(path.read_bytes()):08x}.osm")
    if not out.exists():
        tmp = private_tmp(out)
        tmp.unlink(missing_ok=True)
        try:
            with osmium.SimpleWriter(str(tmp)) as writer:
                for obj in osmium.FileProcessor(str(path)):
                    writer.add(obj)
        except RuntimeError as exc:
            raise NetworkBuildError(f"cannot read {path}: {exc}") from None
        os.replace(tmp, out)
    return out


def _check_osm_readable(path: Path) -> None:
    """Fail early, with the file named, on a file that is not OSM XML."""
    gz = str(path).lower().endswith(".gz")
    try:
        with (gzip.open if gz else open)(path, "rb") as fh:
            head = fh.read(2048)
            if gz:  # a cut-off download: read the stream to its end (gzip checks its length and CRC there)
                while fh.read(1 << 20):
                    pass
    except (OSError, EOFError, zlib.error) as exc:
        raise NetworkBuildError(f"cannot read {path}: {exc}") from None
    if b"<osm" not in head:
        raise NetworkBuildError(f"{path} is not an OpenStreetMap XML file (no <osm> element)")


def _netconvert_osm(spec: WorldSpec, out: Path) -> None:
    src = osm_source(spec)
    _check_osm_readable(src)
    try:
        _run_tool([sumo_binary("netconvert"), "--osm-files", str(src), "-o", str(out),
                   "--keep-edges.by-vclass", "passenger", "--remove-edges.isolated", "true",
                   "--geometry.remove", "true", "--junctions.join", "true", "--tls.guess-signals", "true",
                   "--osm.sidewalks", "false", "--no-turnarounds", "true",
                   "--proj.utm", "true"], f"netconvert on {spec.get('path')}")
    except NetworkBuildError as exc:
        if "No edges loaded" in str(exc):
            raise NetworkBuildError(f"no drivable road (no way open to passenger cars) in {spec.get('path')}") from None
        raise


def _highway_env_lanes(layout: str):
    """The lane graph of a highway-env layout: {(from, to): [lane, ...]} (its own frame)."""
    import highway_env  # noqa: F401  (registers the envs)
    from highway_env.envs import HighwayEnv, IntersectionEnv, MergeEnv, RoundaboutEnv

    cls = {"highway": HighwayEnv, "merge": MergeEnv, "roundabout": RoundaboutEnv,
           "intersection": IntersectionEnv}[layout]
    env = cls()
    env.reset(seed=0)
    graph = env.unwrapped.road.network.graph
    env.close()
    return {(a, b): lanes for a, nbrs in graph.items() for b, lanes in nbrs.items()}


def _highway_env_to_plain(layout: str, length_cap_m: float, stem: Path) -> tuple[Path, Path]:
    """Write SUMO plain nodes / edges for a highway-env layout, y mirrored into the world frame."""
    graph = _highway_env_lanes(layout)
    node_pts: dict[str, list[np.ndarray]] = {}
    edges_xml = []
    for (a, b), lanes in graph.items():
        length = min(lanes[0].length, length_cap_m)
        s = np.linspace(0.0, length, max(2, int(length // 2.0) + 1))
        centre = np.mean([[lane.position(si, 0.0) for si in s] for lane in lanes], axis=0)
        xy = frames.xy_world_from_highway_env(centre)
        node_pts.setdefault(a, []).append(xy[0])
        node_pts.setdefault(b, []).append(xy[-1])
        shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in xy)
        width = float(lanes[0].width_at(0.0))
        edges_xml.append(f'  <edge id="{a}_{b}" from="{a}" to="{b}" numLanes="{len(lanes)}" speed="27.8" '
                         f'width="{width:.2f}" spreadType="center" shape="{shape}"/>')
    nodes_xml = [f'  <node id="{n}" x="{np.mean(p, axis=0)[0]:.2f}" y="{np.mean(p, axis=0)[1]:.2f}" type="priority"/>'
                 for n, p in node_pts.items()]
    nod, edg = stem.with_suffix(".nod.xml"), stem.with_suffix(".edg.xml")
    nod.write_text("<nodes>\n" + "\n".join(nodes_xml) + "\n</nodes>\n")
    edg.write_text("<edges>\n" + "\n".join(edges_xml) + "\n</edges>\n")
    return nod, edg


def _netconvert_highway(spec: WorldSpec, out: Path) -> None:
    plain = out.parent / f"plain-{os.getpid()}"  # this process's own, as the output's name (sim.paths.private_tmp)
    nod, edg = _highway_env_to_plain(spec.get("layout"), spec.get("length_m"), plain)
    try:
        _run_tool([sumo_binary("netconvert"), "-n", str(nod), "-e", str(edg), "-o", str(out),
                   "--no-turnarounds", "true", "--offset.disable-normalization", "true"], "netconvert (highway-env)")
    finally:
        for f in (nod, edg):
            f.unlink(missing_ok=True)


def build_net_file(spec: WorldSpec) -> Path:
    """The SUMO network file of a spec, built once into the cache."""
    folder = cache_dir("nets", f"{spec.kind.value}-{spec.key}")
    out = folder / "net.net.xml"
    if out.exists():
        return out
    tmp = private_tmp(out)
    if spec.kind in (WorldKind.GRID, WorldKind.SPIDER, WorldKind.RANDOM):
        _netgenerate(spec, tmp)
    elif spec.kind is WorldKind.OSM:
        _netconvert_osm(spec, tmp)
    else:
        _netconvert_highway(spec, tmp)
    os.replace(tmp, out)
    return out


# ----------------------------------------------------------------------------------------------
# Reading a network


def load_network(net_file: Path, what: str = "") -> RoadNetwork:
    """Read a .net.xml into a RoadNetwork; raises NetworkBuildError if it has no drivable road."""
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    edges: dict[str, Edge] = {}
    internal: list[Lane] = []
    pairs = set()
    for e in net.getEdges(withInternal=True):
        lanes = [Lane(lane.getID(), e.getID(), lane.getIndex(), np.array(lane.getShape(), dtype=float)[:, :2],
                      float(lane.getWidth())) for lane in e.getLanes() if lane.allows("passenger")]
        if not lanes:
            continue
        if e.getFunction() == "internal":
            internal.extend(lanes)
            continue
        pairs.add((e.getFromNode().getID(), e.getToNode().getID()))
        edges[e.getID()] = Edge(e.getID(), e.getFromNode().getID(), e.getToNode().getID(), lanes,
                                float(e.getLength()), float(e.getSpeed()), False)
    if not edges:
        raise NetworkBuildError(f"no drivable road (no edge open to passenger cars) in {what or net_file}")
    for e in edges.values():
        e.has_opposite = (e.to_node, e.from_node) in pairs
    junctions = []
    for node in net.getNodes():
        shape = (
            np.array(node.getShape(), dtype=float).reshape(
                -1, 3 if node.getShape() and len(node.getShape()[0]) == 3 else 2
            )[:, :2]
            if node.getShape()
            else np.zeros((0, 2))
        )
        junctions.append(
            Junction(node.getID(), node.getType(), shape, len(node.getIncoming()) + len(node.getOutgoing()))
        )
    (xmin, ymin), (xmax, ymax) = net.getBBoxXY()
    return RoadNetwork(Path(net_file), edges, junctions, (xmin, ymin, xmax, ymax), internal)


# ----------------------------------------------------------------------------------------------
# OSM features: buildings and trees


_NUM = re.compile(r"[-+]?\d*\.?\d+")


def _parse_height(tags) -> float | None:
    h = tags.get("height")
    if h:
        m = _NUM.search(h)
        if m:
            value = float(m.group())
            return value * 0.3048 if "ft" in h or "'" in h else value
    levels = tags.get("building:levels")
    if levels:
        m = _NUM.search(levels)
        if m:
            return 3.0 * float(m.group()) + 1.0
    return None


def read_osm_features(src: Path, net_file: Path, rng: np.random.Generator, style_height_m) -> OsmFeatures:
    """Building footprints (heights from tags, else from ``style_height_m(rng)``) and trees of the OSM XML
    file ``src`` (:func:`osm_source`), as a real extract has them: buildings from closed ways and from
    multipolygon relations (their outer rings; a courtyard, an inner ring, is filled), ``building:part``
    pieces in place of the outline they lie in, trees and tree rows; what the file leaves incomplete (a
    node or a member beyond the extract's edge) is skipped and counted in ``OsmFeatures.skipped``.

    Coordinates are projected exactly as netconvert projected the roads (sumolib's convertLonLat2XY).
    """
    import osmium
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    feats = OsmFeatures()
    skipped = feats.skipped

    def xy_of(lon, lat):
        return net.convertLonLat2XY(lon, lat)

    candidates: set[int] = set()  # area ids (way id * 2, relation id * 2 + 1) that should give a building
    assembled: set[int] = set()
    outlines: list[Building] = []
    parts: list[Building] = []
    try:
        fp = osmium.FileProcessor(str(src)).with_locations().with_areas()
        for obj in fp:
            tags = obj.tags
            is_building = "building" in tags or "building:part" in tags
            if obj.is_node() and tags.get("natural") == "tree":
                x, y = xy_of(obj.location.lon, obj.location.lat)
                feats.trees.append(Tree(np.array([x, y]), float(rng.uniform(2.0, 4.5)), float(rng.uniform(6.0, 12.0))))
            elif obj.is_way() and is_building and len(obj.nodes) >= 4 and obj.nodes[0].ref == obj.nodes[-1].ref:
                candidates.add(obj.id * 2)
            elif obj.is_relation() and is_building and tags.get("type") == "multipolygon":
                candidates.add(obj.id * 2 + 1)
            elif obj.is_area() and is_building:
                assembled.add(obj.id)
                for outer in obj.outer_rings():
                    pts = _ring_xy(outer, xy_of)
                    if pts is None:
                        continue
                    skipped["courtyards_filled"] += sum(1 for _ in obj.inner_rings(outer))
                    h = _parse_height(tags)
                    b = Building(pts, h if h else float(style_height_m(rng)))
                    (parts if "building:part" in tags and "building" not in tags else outlines).append(b)
            elif obj.is_way() and tags.get("natural") == "tree_row":
                feats.trees.extend(_tree_row_trees(obj, xy_of, rng, skipped))
    except (RuntimeError, osmium.InvalidLocationError) as exc:
        raise NetworkBuildError(f"cannot read OSM features of {src}: {exc}") from None
    skipped["buildings_incomplete"] = len(candidates - assembled)
    for b in outlines:
        if any(_inside(b.footprint, part.footprint.mean(axis=0)) for part in parts):
            skipped["outlines_replaced_by_parts"] += 1
        else:
            feats.buildings.append(b)
    feats.buildings.extend(parts)
    return feats


def _ring_xy(ring, xy_of) -> np.ndarray | None:
    """An OSM ring's nodes in the network's frame [N, 2] m, counter-clockwise and not closed (None: fewer
    than three distinct corners)."""
    pts = np.array([xy_of(nd.lon, nd.lat) for nd in ring], dtype=float)
    if len(pts) < 4:
        return None
    pts = pts[:-1] if np.allclose(pts[0], pts[-1]) else pts
    area2 = np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    return pts[::-1] if area2 < 0 else pts


def _tree_row_trees(way, xy_of, rng, skipped: dict) -> list:
    """The trees of a ``natural=tree_row`` way: each run of consecutive nodes with a location is a row (a node
    beyond the extract's edge breaks it, counted in ``skipped["tree_row_gaps"]``)."""
    trees, run = [], []
    for nd in list(way.nodes) + [None]:
        if nd is not None and nd.location.valid():
            run.append(xy_of(nd.lon, nd.lat))
            continue
        skipped["tree_row_gaps"] += int(nd is not None)
        trees.extend(_tree_row(np.array(run, float).reshape(-1, 2), rng))
        run = []
    return trees


def _tree_row(pts: np.ndarray, rng) -> list[Tree]:
    """Trees every ~9 m along a polyline [N, 2] (none for fewer than two points)."""
    trees = []
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(np.linalg.norm(b - a) // 9.0))
        for t in np.arange(n) / n:
            trees.append(Tree(a + t * (b - a), float(rng.uniform(2.0, 4.0)), float(rng.uniform(6.0, 11.0))))
    return trees


def _inside(poly: np.ndarray, xy: np.ndarray) -> bool:
    """Is ``xy`` inside the polygon [N, 2] (even-odd rule)?"""
    x, y = float(xy[0]), float(xy[1])
    xs, ys = poly[:, 0], poly[:, 1]
    xs2, ys2 = np.roll(xs, -1), np.roll(ys, -1)
    crosses = (ys > y) != (ys2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        at = xs + (y - ys) * (xs2 - xs) / (ys2 - ys)
    return bool(np.count_nonzero(crosses & (x < at)) % 2)
