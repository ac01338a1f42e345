"""The shipped scenario files (``scenarios/*.toml``) and their loader: ``load_scenario("default")`` or a path.

The types a scenario file becomes, their validation and the file reader are :mod:`sim.scenario`'s; this
package names the files that ship with the product.
"""

from __future__ import annotations

from pathlib import Path

from sim.scenario import Scenario, ScenarioError, read_scenario

SCENARIO_DIR = Path(__file__).resolve().parent
DEFAULT_SCENARIO = "default"


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path | None = None) -> Scenario:
    """A shipped scenario by name, or a scenario file by path; validated."""
    name_or_path = name_or_path or DEFAULT_SCENARIO
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ScenarioError(f"unknown scenario {str(name_or_path)!r}; shipped: {scenario_names()}")
    return read_scenario(path)
