"""Scenario files load into validated frozen dataclasses; errors name the offending field."""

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


@pytest.mark.parametrize("body,match", [
    ('world = "grid"\n[route]\nlenght_m = 10.0\n', "route.lenght_m"),
    ('world = "grid"\n[route]\nlength_m = -5.0\n', r"route.length_m=-5.0 is outside"),
    ('world = "grid"\n[ground]\nseason = "monsoon"\n', "season"),
    ('world = "grid"\nseed = "zero"\n', "seed"),
    ('world = "volcano"\n', "unknown world kind"),
    ('[route]\nlength_m = 10.0\n', "missing field 'world'"),
    ('world = "grid"\n[route\n', "not valid TOML"),
])
def test_bad_scenarios_name_the_field(tmp_path, body, match):
    p = tmp_path / "s.toml"
    p.write_text(body)
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


def test_unknown_scenario_name():
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("atlantis")


def test_world_override():
    s = load_scenario().with_world("spider:seed=4")
    assert s.world.startswith("spider:") and "seed=4" in s.world


@pytest.mark.parametrize("name", ["suburb", "highway", "osm"])
def test_shipped_scenarios_drive(name):
    """Each shipped scenario builds its world, starts SUMO and drives with both sensors."""
    import numpy as np

    from sim.env import CrossViewLoopEnv

    env = CrossViewLoopEnv(name, images="always")
    try:
        obs, info = env.reset(seed=0)
        for _ in range(30):
            obs, _, term, _, info = env.step(np.zeros(4, np.float32))
            assert not term
        assert obs["ground"].std() > 5 and obs["tile"].std() > 5
        assert info["distance_m"] > 0
    finally:
        env.close()
