"""The scenario's types (sim.scenario): validated frozen dataclasses, modes as enums, errors that name the
field, and the file reader."""

import pytest

from sim.fusion import FusionMode
from sim.scenario import ControlMode, LocalizationConfig, Scenario, ScenarioError, read_scenario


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
        read_scenario(p)


def test_modes_are_enums_from_a_file_and_from_a_replace(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('world = "grid"\n[localization]\nfusion = "filter"\n[control]\nmode = "closed"\n')
    s = read_scenario(p)
    assert s.name == "s" and s.localization.fusion is FusionMode.FILTER and s.control.mode is ControlMode.CLOSED
    back = s.replace(localization={"fusion": "replace"}, control={"mode": ControlMode.OPEN})
    assert back.localization.fusion is FusionMode.REPLACE and back.control.mode is ControlMode.OPEN
    assert f"{back.localization.fusion}" == "replace"  # written into names and JSON as its value
    with pytest.raises(ScenarioError, match=r"localization.fusion='kalman' is not one of \['replace', 'filter'\]"):
        LocalizationConfig(fusion="kalman")
    with pytest.raises(ScenarioError, match="control.mode"):
        s.replace(control={"mode": "autopilot"})


def test_the_prior_a_fix_is_told_depends_on_the_fusion():
    s = Scenario(name="x", world="grid")
    assert s.prior.rotation_noise_for(FusionMode.FILTER) == s.prior.filter_rotation_noise_deg
    assert s.prior.rotation_noise_for(FusionMode.REPLACE) == s.prior.rotation_noise_deg


def test_world_override():
    s = Scenario(name="x", world="grid:seed=1").with_world("spider:seed=4")
    assert s.world.startswith("spider:") and "seed=4" in s.world
