import os

import numpy as np
import pytest

os.environ.setdefault("CVLOOP_CACHE", os.path.join(os.path.dirname(__file__), "..", "cache", "tests"))


@pytest.fixture(scope="session")
def small_world():
    """A 2 x 2 block urban grid (about 320 m across) built once per test session."""
    from sim.world import build_world

    return build_world("grid:seed=5,blocks=2,block_m=100")


@pytest.fixture()
def rng():
    return np.random.default_rng(0)
