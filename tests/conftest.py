import dataclasses
import math
import os

import numpy as np
import pytest

from tests.worlds import SMALL, small_scenario_file

os.environ.setdefault("CVLOOP_CACHE", os.path.join(os.path.dirname(__file__), "..", "cache", "tests"))
if os.environ.get("PYTEST_XDIST_WORKER"):
    # pytest -n K: K worker processes on as many cores, one thread each (torch, OpenMP, numba, read at their
    # import; subprocesses inherit it), as the benchmarks' own workers run, not K x cores threads contending.
    for var in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")


@pytest.fixture(scope="session")
def small_world():
    """A 2 x 2 block urban grid (about 320 m across): the process's kept world (sim.scene), if still kept."""
    from sim import scene

    return scene.world(SMALL)


@pytest.fixture(scope="session")
def small_scenario(tmp_path_factory):
    """The default scenario on the small world: a scenario file's path."""
    return small_scenario_file(tmp_path_factory.mktemp("scenario"))


@pytest.fixture()
def rng():
    return np.random.default_rng(0)


SAME_TIME = dict(sun_azimuth_deg=220.0, sun_elevation_deg=38.0, season="summer")


@pytest.fixture(scope="session")
def flat_pair(small_world):
    """The small world without solids, both sensors at one time, no noise: (camera, satellite, xy, yaw)
    of a pose in the middle of a lane."""
    from sim.sensors import GroundCamera, GroundConditions, SatelliteCamera, SatelliteCapture
    from sim.world import SolidsBuilder

    w = dataclasses.replace(small_world, solids=SolidsBuilder().build(), sat_cars=np.zeros((0, 5)),
                            sat_car_colour=np.zeros((0, 3), np.float32))
    cam = GroundCamera(w, conditions=GroundConditions(noise_sigma=0.0, tilt_sigma_deg=0.0, **SAME_TIME))
    sat = SatelliteCamera(w, SatelliteCapture(exposure=1.0, colour_gain=(1, 1, 1), blur_sigma_px=0.0, noise_sigma=0.0,
                                              jpeg_quality=100, **SAME_TIME))
    lane = list(w.network.edges.values())[2].lanes[0]
    p0, p1 = lane.shape[0], lane.shape[-1]
    return cam, sat, p0 + 0.5 * (p1 - p0), math.atan2(*(p1 - p0)[::-1])
