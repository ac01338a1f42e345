"""The shipped scenario files: each loads by name and drives; an unknown name is a clear error."""

import dataclasses

import pytest

from scenarios import ScenarioError, load_scenario, scenario_names


def test_shipped_scenarios_load():
    assert {"default", "suburb", "highway"} <= set(scenario_names())
    for name in scenario_names():
        s = load_scenario(name)
        assert s.name == name and s.route.length_m > 0
    d = load_scenario()
    assert d.name == "default" and d.world.startswith("grid")
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.seed = 3  # type: ignore[misc]


def test_unknown_scenario_name():
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("atlantis")


@pytest.mark.parametrize("name", ["suburb", "highway", "osm"])
def test_shipped_scenarios_drive(name):
    """Each shipped scenario builds its world, starts SUMO and drives with both sensors."""
    import numpy as np

    from sim.env import CrossViewLoopEnv

    env = CrossViewLoopEnv(load_scenario(name), images="always")
    try:
        obs, info = env.reset(seed=0)
        for _ in range(30):
            obs, _, term, _, info = env.step(np.zeros(4, np.float32))
            assert not term
        assert obs["ground"].std() > 5 and obs["tile"].std() > 5
        assert info["distance_m"] > 0
    finally:
        env.close()
