"""The process's kept world and cameras (sim.scene)."""

import pytest

from tests.worlds import SMALL


def test_a_world_and_its_cameras_are_kept_until_another_world_is_asked_for():
    from sim import scene
    from sim.sensors import GroundConditions, SatelliteCapture
    from sim.spec import parse_world_spec

    w = scene.world(SMALL)
    assert scene.world(str(parse_world_spec(SMALL))) is w  # one world, however its spec is spelt
    g, s = scene.ground_camera(SMALL), scene.satellite_camera(SMALL)
    assert scene.ground_camera(SMALL) is g and scene.satellite_camera(SMALL) is s and g.world is w
    assert scene.ground_camera(SMALL, "paper") is not g  # another camera kind
    other = [scene.ground_camera(SMALL, conditions=GroundConditions(sun_azimuth_deg=a)) for a in (10.0, 20.0, 30.0)]
    assert scene.ground_camera(SMALL, conditions=GroundConditions(sun_azimuth_deg=30.0)) is other[-1]
    assert scene.ground_camera(SMALL) is not g  # the least recently used fell out (two are kept)
    assert scene.scene(SMALL, "default", GroundConditions(), SatelliteCapture())[2] is s
    scene.world("grid:seed=6,blocks=2,block_m=100")  # another world: the kept one and its cameras go
    assert scene.kept_spec() == str(parse_world_spec("grid:seed=6,blocks=2,block_m=100"))
    assert scene.world(SMALL) is not w
    with pytest.raises(ValueError, match="camera 'fisheye'"):
        scene.ground_camera(SMALL, "fisheye")
