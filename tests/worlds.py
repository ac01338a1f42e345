"""What the tests share: the small world, scenarios on it, a SUMO drive."""

from pathlib import Path

SMALL = "grid:seed=5,blocks=2,block_m=100"  # a 2 x 2 block urban grid, about 320 m across


def small(scenario: str = "default", **sections):
    """Shipped ``scenario`` on :data:`SMALL` with ``sections`` replaced (``route={"length_m": 300.0}``)."""
    from scenarios import load_scenario

    return load_scenario(scenario).with_world(SMALL).replace(**sections)


def small_scenario_file(folder: Path) -> str:
    """The default scenario on :data:`SMALL`, written to ``folder/small.toml``; its path (for
    ``--scenarios``). A drift test exercises the benchmark, not the size of the world each worker builds."""
    from scenarios import SCENARIO_DIR

    text = (SCENARIO_DIR / "default.toml").read_text()
    line = 'world = "grid:seed=1"'
    if text.count(line) != 1:
        raise AssertionError(f"scenarios/default.toml no longer has the line {line!r}")
    path = Path(folder) / "small.toml"
    path.write_text(text.replace(line, f'world = "{SMALL}"'))
    return str(path)


def drive(sim, n: int) -> list:
    """``n`` steps of the traffic simulation ``sim``: the ego's state after each (each step must succeed)."""
    states = []
    for _ in range(n):
        assert sim.step()
        states.append(sim.ego())
    return states
