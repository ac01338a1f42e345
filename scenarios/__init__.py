"""Scenario files (TOML) and their typed loader: ``load_scenario("default")`` or a path.

A scenario file has tables that map one-to-one onto frozen dataclasses; an unknown key, a wrong
type or an out-of-range value is a :class:`ScenarioError` naming the field (``route.length_m``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from sim.errors import CvloopError
from sim.sensors import GroundConditions, SatelliteCapture
from sim.spec import parse_world_spec

SCENARIO_DIR = Path(__file__).resolve().parent
DEFAULT_SCENARIO = "default"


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


@dataclass(frozen=True)
class Scenario:
    name: str
    world: str  # world spec, e.g. "grid:seed=3"
    seed: int = 0
    route: RouteConfig = field(default_factory=RouteConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    ground: GroundConditions = field(default_factory=GroundConditions)
    satellite: SatelliteCapture = field(default_factory=SatelliteCapture)

    def with_world(self, world: str | None) -> "Scenario":
        return self if world is None else dataclasses.replace(self, world=str(parse_world_spec(world)))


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


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path | None = None) -> Scenario:
    """Load a shipped scenario by name or a scenario file by path; validated."""
    name_or_path = name_or_path or DEFAULT_SCENARIO
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ScenarioError(f"unknown scenario {str(name_or_path)!r}; shipped: {scenario_names()}")
    if not path.is_file():
        raise ScenarioError(f"scenario file not found: {path}")
    try:
        table = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
    table.setdefault("name", path.stem)
    if "world" not in table:
        raise ScenarioError(f"{path}: missing field 'world'")
    try:
        parse_world_spec(table["world"])
    except CvloopError as exc:
        raise ScenarioError(f"{path}: world: {exc}") from None
    try:
        return _build(Scenario, table, "")
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
