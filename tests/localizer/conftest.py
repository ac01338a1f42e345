"""Fixtures of the localizer tests: the small world with nothing standing on it, rendered."""

import dataclasses

import numpy as np
import pytest

from sim.sensors import GroundCamera, GroundConditions, SatelliteCamera
from sim.world import SolidsBuilder


@pytest.fixture(scope="session")
def flat(small_world):
    """The small world's ground (markings, kerbs, wear) with nothing standing on it."""
    w = dataclasses.replace(small_world, solids=SolidsBuilder().build(), sat_cars=np.zeros((0, 5)),
                            sat_car_colour=np.zeros((0, 3), np.float32))
    return w, GroundCamera(w, conditions=GroundConditions(tilt_sigma_deg=0.0)), SatelliteCamera(w)
