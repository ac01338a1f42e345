"""World specs: ``kind:key=value,...`` strings parsed into a frozen, validated dataclass.

Examples: ``grid``, ``grid:seed=3,blocks=8``, ``spider:arms=7``, ``random:seed=2``,
``highway:layout=roundabout``, ``osm:path/to/map.osm`` (``.osm``, ``.osm.gz``, ``.osm.pbf``; ``bbox=W,S,E,N`` crops
it to a box of longitudes and latitudes).
A world is a pure function of its spec (the seed is part of it).
"""

from __future__ import annotations

import enum
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from errors import WorldSpecError


class WorldKind(str, enum.Enum):
    GRID = "grid"
    SPIDER = "spider"
    RANDOM = "random"
    OSM = "osm"
    HIGHWAY = "highway"


class Style(str, enum.Enum):
    """How the world builder fills blocks: dense city, detached houses, or open country."""

    URBAN = "urban"
    SUBURBAN = "suburban"
    RURAL = "rural"


HIGHWAY_LAYOUTS = ("highway", "merge", "roundabout", "intersection")

# Per kind: option -> (type, default, (min, max) or choices). Units in the names.
_COMMON = {
    "seed": (int, 0, (0, 2**31 - 1)),
    "lanes": (int, 1, (1, 4)),
    "parking": (float, 0.4, (0.0, 1.0)),  # fraction of streets with a parking strip
    "trees": (float, 0.6, (0.0, 1.0)),  # fraction of sidewalks lined with trees
}
# The netgenerate kinds' lane width [m]: SUMO's default, or what a spec sets (real lanes run about 2.7-3.75 m;
# highway-env's layouts are 4 m).
_LANE = {"lane_m": (float, 3.2, (2.5, 5.0))}
# Options added after world specs were stored (split files, caches): left out of the canonical spec at their
# default, so that every spec written before them keeps its text and its cache key.
_SILENT_AT_DEFAULT = {"lane_m": 3.2, "bidi": 1.0}
_OPTIONS: dict[WorldKind, dict] = {
    WorldKind.GRID: {"blocks": (int, 6, (1, 30)), "block_m": (float, 120.0, (40.0, 400.0)),
                     "perturb_m": (float, 8.0, (0.0, 40.0)), "style": (str, "urban", Style), **_LANE,
                     "bidi": (float, 1.0, (0.0, 1.0))},  # the share of inner streets left two-way (else one-way)
    WorldKind.SPIDER: {"arms": (int, 7, (3, 16)), "circles": (int, 4, (1, 20)),
                       "radius_m": (float, 90.0, (40.0, 400.0)), "perturb_m": (float, 5.0, (0.0, 40.0)),
                       "style": (str, "suburban", Style), **_LANE},
    WorldKind.RANDOM: {"iterations": (int, 60, (5, 2000)), "min_m": (float, 70.0, (30.0, 500.0)),
                       "max_m": (float, 170.0, (40.0, 1000.0)), "style": (str, "suburban", Style), **_LANE,
                       "bidi": (float, 1.0, (0.0, 1.0))},  # the share of roads built two-way (else one-way)
    WorldKind.OSM: {"path": (str, "", None), "style": (str, "urban", Style),
                    "fill": (int, 0, (0, 1)),  # 1: also synthesise buildings and street trees
                    "bbox": (str, "", None)},  # "W,S,E,N" [deg]: a bounding-box crop of the file
    WorldKind.HIGHWAY: {"layout": (str, "highway", HIGHWAY_LAYOUTS), "length_m": (float, 1500.0, (200.0, 10000.0)),
                        "style": (str, "rural", Style)},
}


@dataclass(frozen=True)
class WorldSpec:
    """A validated world spec. ``options`` holds every option of the kind, defaults filled in."""

    kind: WorldKind
    options: tuple[tuple[str, object], ...] = field(default_factory=tuple)

    def get(self, key: str):
        return dict(self.options)[key]

    @property
    def seed(self) -> int:
        return int(self.get("seed"))

    @property
    def style(self) -> Style:
        return Style(self.get("style"))

    def with_options(self, **overrides) -> "WorldSpec":
        opts = dict(self.options)
        opts.update(overrides)
        return parse_world_spec(self.kind.value + ":" + ",".join(f"{k}={v}" for k, v in opts.items()))

    def __str__(self) -> str:
        """The canonical spec (every option, sorted; an empty text option such as no ``bbox``, and an option of
        ``_SILENT_AT_DEFAULT`` at its default, left out)."""
        shown = [(k, v) for k, v in self.options if v != "" and _SILENT_AT_DEFAULT.get(k, object()) != v]
        return self.kind.value + ":" + ",".join(f"{k}={v}" for k, v in shown)

    @property
    def key(self) -> str:
        """Short content hash naming this world's cache entries (includes the OSM file's bytes)."""
        h = hashlib.sha1(str(self).encode())
        if self.kind is WorldKind.OSM:
            h.update(Path(self.get("path")).read_bytes())
        return h.hexdigest()[:12]


def _coerce(kind: WorldKind, key: str, raw: str, typ, bounds):
    try:
        value = typ(raw)
    except ValueError:
        raise WorldSpecError(f"world '{kind.value}': option {key}={raw!r} is not a {typ.__name__}") from None
    if isinstance(bounds, tuple) and len(bounds) == 2 and not isinstance(bounds[0], str):
        lo, hi = bounds
        if not lo <= value <= hi:
            raise WorldSpecError(f"world '{kind.value}': option {key}={value} is outside [{lo}, {hi}]")
    elif isinstance(bounds, type) and issubclass(bounds, enum.Enum):
        allowed = [m.value for m in bounds]
        if value not in allowed:
            raise WorldSpecError(f"world '{kind.value}': option {key}={value!r} is not one of {allowed}")
    elif isinstance(bounds, tuple):
        if value not in bounds:
            raise WorldSpecError(f"world '{kind.value}': option {key}={value!r} is not one of {list(bounds)}")
    return value


def parse_bbox(text: str) -> tuple[float, float, float, float]:
    """An OSM spec's ``bbox``, ``W,S,E,N`` [deg of longitude / latitude], as a tuple; WorldSpecError if it is not."""
    try:
        w, s, e, n = (float(v) for v in str(text).split(","))
    except ValueError:
        raise WorldSpecError(f"world 'osm': bbox={text!r} is not W,S,E,N (four numbers)") from None
    if not (-180.0 <= w < e <= 180.0 and -90.0 <= s < n <= 90.0):
        raise WorldSpecError(f"world 'osm': bbox={text} needs -180 <= W < E <= 180 and -90 <= S < N <= 90")
    return w, s, e, n


def _join_bbox(parts: list[str]) -> list[str]:
    """An OSM spec's ``bbox=W,S,E,N`` spans four comma-separated parts: join them into one."""
    out, k = [], 0
    while k < len(parts):
        if parts[k].strip().startswith("bbox=") and parts[k].strip() != "bbox=":
            out.append(",".join(p.strip() for p in parts[k:k + 4]))
            k += 4
        else:
            out.append(parts[k])
            k += 1
    return out


def parse_world_spec(text: str | WorldSpec) -> WorldSpec:
    """Parse ``kind[:k=v,...]``; ``osm:PATH[,k=v...]`` takes the path first. Raises WorldSpecError."""
    if isinstance(text, WorldSpec):
        return text
    text = str(text).strip()
    head, _, rest = text.partition(":")
    try:
        kind = WorldKind(head.strip().lower())
    except ValueError:
        raise WorldSpecError(
            f"unknown world kind {head!r}; expected one of {[k.value for k in WorldKind]}") from None
    allowed = {**_COMMON, **_OPTIONS[kind]}
    given: dict[str, str] = {}
    parts = [p for p in rest.split(",") if p.strip()] if rest else []
    if kind is WorldKind.OSM and parts and "=" not in parts[0]:
        given["path"] = parts.pop(0).strip()
    if kind is WorldKind.OSM:
        parts = _join_bbox(parts)
    for part in parts:
        key, eq, value = part.partition("=")
        key = key.strip()
        if not eq:
            raise WorldSpecError(f"world '{kind.value}': expected key=value, got {part!r}")
        if key not in allowed:
            raise WorldSpecError(f"world '{kind.value}': unknown option {key!r}; known: {sorted(allowed)}")
        given[key] = value.strip()
    options = {}
    for key, (typ, default, bounds) in allowed.items():
        options[key] = _coerce(kind, key, given[key], typ, bounds) if key in given else default
    if kind is WorldKind.OSM:
        path = Path(str(options["path"]))
        if not options["path"]:
            raise WorldSpecError("world 'osm': no file given; use osm:path/to/map.osm")
        if not path.is_file():
            raise WorldSpecError(f"world 'osm': file not found: {path}")
        if not str(path).lower().endswith((".osm", ".osm.gz", ".osm.pbf")):
            raise WorldSpecError(f"world 'osm': {path} is not .osm, .osm.gz or .osm.pbf")
        if options["bbox"]:
            parse_bbox(options["bbox"])
    if kind is WorldKind.RANDOM and options["min_m"] >= options["max_m"]:
        raise WorldSpecError("world 'random': min_m must be below max_m")
    return WorldSpec(kind, tuple(sorted(options.items())))
