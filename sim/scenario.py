"""The scenario's types: frozen dataclasses, one per table of a scenario file, validated on construction,
and :func:`read_scenario`, the reader of such a file (TOML).

A scenario file has tables that map one-to-one onto these dataclasses; an unknown key, a wrong type or an
out-of-range value is a :class:`ScenarioError` naming the field (``route.length_m``). The modes are enums
(:class:`ControlMode`, :class:`sim.fusion.FusionMode`); a field given as the mode's string is turned into it.
The shipped scenario files and their names live in the top-level ``scenarios`` package.
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from errors import CvloopError
from sim.fusion import FusionMode
from sim.sensors import GroundConditions, SatelliteCapture
from sim.spec import parse_world_spec


class ScenarioError(CvloopError):
    pass


@dataclass(frozen=True)
class RouteConfig:
    length_m: float = 5000.0
    speed_mps: float = 12.0  # ego's maximum speed [m/s]

    def __post_init__(self):
        _range("route.length_m", self.length_m, 50.0, 100_000.0)
        _range("route.speed_mps", self.speed_mps, 1.0, 40.0)


@dataclass(frozen=True)
class TrafficConfig:
    density_per_lane_km: float = 6.0

    def __post_init__(self):
        _range("traffic.density_per_lane_km", self.density_per_lane_km, 0.0, 60.0)


class ControlMode(enum.StrEnum):
    """Who drives the ego: SUMO along the route (``open``: localization does not change the motion), or
    highway-env's controllers steering by the *estimate* (``closed``: sim.control; errors have consequences)."""

    OPEN = "open"
    CLOSED = "closed"


@dataclass(frozen=True)
class OdometryConfig:
    preset: str = "consumer"  # sim.odometry.PRESETS

    def __post_init__(self):
        from sim.odometry import PRESETS

        if self.preset not in PRESETS:
            raise ScenarioError(f"odometry.preset={self.preset!r} is not one of {sorted(PRESETS)}")


@dataclass(frozen=True)
class LocalizationConfig:
    """When fixes happen and which are accepted."""

    localizer: str = "classical"  # default localizer of `cvloop run` (--localizer overrides)
    every_m: float = 10.0  # a fix every this many metres of odometry distance (0: off)
    every_s: float = 0.0  # ... or every this many seconds (0: off)
    # Near a turn of the route (the estimate within turn_within_m of a junction interior whose heading
    # changes by turn_min_deg or more) a fix every turn_every_m metres instead (0: off). In a turn the
    # estimate's along-road error becomes an error across the new lane (see LoopCore._fix_spacing_m). The
    # same turn_within_m and turn_min_deg say which single fixes the summary counts as near a turn.
    turn_every_m: float = 0.0
    turn_within_m: float = 10.0
    turn_min_deg: float = 30.0
    confidence_threshold: float = 0.2  # fixes below this confidence are rejected (fusion "replace")
    fusion: FusionMode = FusionMode.REPLACE  # each fix replaces the estimate, or a particle filter weighs them
    particles: int = 1000  # particles of the "filter" fusion

    def __post_init__(self):
        _mode(self, "fusion", FusionMode, "localization.fusion")
        _range("localization.particles", self.particles, 10, 100_000)
        _range("localization.every_m", self.every_m, 0.0, 10_000.0)
        _range("localization.every_s", self.every_s, 0.0, 10_000.0)
        _range("localization.turn_every_m", self.turn_every_m, 0.0, 10_000.0)
        _range("localization.turn_within_m", self.turn_within_m, 0.0, 1_000.0)
        _range("localization.turn_min_deg", self.turn_min_deg, 0.0, 180.0)
        _range("localization.confidence_threshold", self.confidence_threshold, 0.0, 1.0)
        if self.every_m == 0.0 and self.every_s == 0.0:
            raise ScenarioError("localization: set every_m or every_s (both are 0)")


@dataclass(frozen=True)
class PriorConfig:
    """What each fix is told about the prior's uncertainty (full widths, as in the paper's sweeps)."""

    rotation_noise_deg: float = 20.0  # the heading lies within prior +- rotation_noise_deg / 2
    search_range_m: float = 40.0  # the position lies within prior +- search_range_m / 2 (east and north)
    # Under fusion "filter" the prior is the filter's estimate, whose heading is far better known than
    # a bare prior's (or a replaced fix's): the heading range (full width, deg) each fix is told then
    # (0: rotation_noise_deg). The figures behind 2.0: docs/findings.md ("The prior a filtered fix is told").
    filter_rotation_noise_deg: float = 2.0

    def __post_init__(self):
        _range("prior.rotation_noise_deg", self.rotation_noise_deg, 0.0, 360.0)
        _range("prior.search_range_m", self.search_range_m, 1.0, 200.0)
        _range("prior.filter_rotation_noise_deg", self.filter_rotation_noise_deg, 0.0, 360.0)

    def rotation_noise_for(self, fusion: FusionMode) -> float:
        """The heading range (full width, degrees) each fix is told under ``fusion``."""
        if fusion == FusionMode.FILTER and self.filter_rotation_noise_deg > 0.0:
            return self.filter_rotation_noise_deg
        return self.rotation_noise_deg


@dataclass(frozen=True)
class SensorConfig:
    camera: str = "default"  # "default" (128 x 512) or "paper" (256 x 1024)
    tile_px: int = 512
    tile_m_per_px: float = 0.2
    tile_snap_m: float = 0.8  # the tile's centre on a world grid of this step (0: at the estimate); see sim.loop

    def __post_init__(self):
        if self.camera not in ("default", "paper"):
            raise ScenarioError(f"sensors.camera={self.camera!r} is not one of ['default', 'paper']")
        _range("sensors.tile_px", self.tile_px, 64, 2048)
        _range("sensors.tile_m_per_px", self.tile_m_per_px, 0.05, 2.0)
        _range("sensors.tile_snap_m", self.tile_snap_m, 0.0, 10.0)


@dataclass(frozen=True)
class ControlConfig:
    mode: ControlMode = ControlMode.OPEN

    def __post_init__(self):
        _mode(self, "mode", ControlMode, "control.mode")


@dataclass(frozen=True)
class Scenario:
    name: str
    world: str  # world spec, e.g. "grid:seed=3"
    seed: int = 0
    route: RouteConfig = field(default_factory=RouteConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    ground: GroundConditions = field(default_factory=GroundConditions)
    satellite: SatelliteCapture = field(default_factory=SatelliteCapture)

    def with_world(self, world: str | None) -> "Scenario":
        return self if world is None else dataclasses.replace(self, world=str(parse_world_spec(world)))

    def replace(self, **sections) -> "Scenario":
        """A copy with fields of sections replaced: ``s.replace(route={"length_m": 300.0})``."""
        kw = {}
        for key, value in sections.items():
            cur = getattr(self, key)
            kw[key] = dataclasses.replace(cur, **value) if isinstance(value, dict) else value
        return dataclasses.replace(self, **kw)


def _mode(config, attr: str, kind: type[enum.Enum], name: str) -> None:
    """Field ``attr`` of the frozen ``config`` as a member of the enum ``kind`` (given as it or its value)."""
    value = getattr(config, attr)
    try:
        object.__setattr__(config, attr, kind(value))
    except ValueError:
        raise ScenarioError(f"{name}={value!r} is not one of {[m.value for m in kind]}") from None


def _range(name: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise ScenarioError(f"{name}={value} is outside [{lo}, {hi}]")


def _build(cls, table: dict, prefix: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if key not in fields:
            raise ScenarioError(f"unknown field {name!r}; known: {sorted(prefix + k for k in fields)}")
        f = fields[key]
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = ""  # required string fields (name, world)
        if dataclasses.is_dataclass(default):
            if not isinstance(value, dict):
                raise ScenarioError(f"{name} must be a table")
            kwargs[key] = _build(type(default), value, name + ".")
            continue
        expected = type(default)
        if issubclass(expected, enum.Enum) and isinstance(value, str):
            kwargs[key] = value  # turned into the mode (or refused, naming the field) by the dataclass
            continue
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if expected is tuple and isinstance(value, list):
            value = tuple(float(v) for v in value)
        if not isinstance(value, expected) or (expected is int and isinstance(value, bool)):
            raise ScenarioError(f"{name}={value!r} must be a {expected.__name__}")
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except ScenarioError:
        raise
    except (CvloopError, ValueError) as exc:
        raise ScenarioError(f"{prefix.rstrip('.') or 'scenario'}: {exc}") from None


def _resolve_osm_path(world: str, base: Path) -> str:
    """``osm:relative/path`` in a scenario file is relative to that file's folder."""
    if not world.startswith("osm:"):
        return world
    head, sep, rest = world[4:].partition(",")
    p = Path(head.strip())
    if "=" in head or p.is_absolute():
        return world
    return f"osm:{(base / p).resolve()}{sep}{rest}"


def read_scenario(path: Path) -> Scenario:
    """The scenario in the TOML file ``path``, validated; its ``name`` defaults to the file's stem and an
    ``osm:`` world's relative path is taken relative to the file's folder."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file not found: {path}")
    try:
        table = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
    table.setdefault("name", path.stem)
    if "world" not in table:
        raise ScenarioError(f"{path}: missing field 'world'")
    table["world"] = _resolve_osm_path(str(table["world"]), path.parent)
    try:
        parse_world_spec(table["world"])
    except CvloopError as exc:
        raise ScenarioError(f"{path}: world: {exc}") from None
    try:
        return _build(Scenario, table, "")
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
