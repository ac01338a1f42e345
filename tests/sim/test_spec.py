"""World specs (sim.spec): bad specs are clear errors of the product error type."""

import pytest

from errors import CvloopError, NetworkBuildError, WorldSpecError
from sim.spec import parse_world_spec


@pytest.mark.parametrize("text,match", [
    ("volcano", "unknown world kind"), ("grid:blocks=abc", "not a int"), ("grid:blocks=0", "outside"),
    ("grid:colour=red", "unknown option"), ("highway:layout=spiral", "not one of"), ("osm:missing.osm", "not found"),
])
def test_bad_world_specs(text, match):
    with pytest.raises(WorldSpecError, match=match):
        parse_world_spec(text)


def test_world_errors_are_cvloop_errors():
    assert issubclass(NetworkBuildError, CvloopError) and issubclass(WorldSpecError, CvloopError)
