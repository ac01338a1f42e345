"""The reference localizers of localizer.base: the oracle (privileged) and odometry alone."""

import numpy as np
import pytest

from errors import CvloopError
from localizer.base import OdometryOnly, Oracle, Pose, Query, ask
from tests.localizer.rendered import on_a_lane


def test_oracle_and_odometry(flat):
    world, cam, sat = flat
    xy, yaw = on_a_lane(world)
    tile, geo = sat.tile(xy + 3.0, 256)
    q = Query(np.zeros((128, 512, 3), np.uint8), tile, geo, xy + 3.0, yaw, cam.K, cam.mount)
    fix = ask(Oracle(sigma_m=0.1, sigma_deg=0.1), q, Pose(xy, yaw))
    assert np.linalg.norm(fix.xy - xy) < 0.5 and fix.confidence == 1.0
    none = ask(OdometryOnly(), q, Pose(xy, yaw))
    assert np.allclose(none.xy, q.prior_xy) and none.confidence == 0.0
    with pytest.raises(CvloopError, match="needs the ground truth"):  # the query itself carries none
        Oracle().localize(q)
