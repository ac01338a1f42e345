"""Recorded trajectories (sim.trajectory): a SUMO drive saved to CSV and replayed without SUMO."""

import numpy as np
import pytest

from sim.traffic import TrafficSim, plan_route
from sim.trajectory import Trajectory
from tests.worlds import drive


def test_recorded_trajectory_replays_without_sumo(small_world, tmp_path):
    r = plan_route(small_world.network, 400.0, np.random.default_rng(4))
    with TrafficSim(small_world.network, r, seed=0, density=0.0) as sim:
        states = drive(sim, 100)
    traj = Trajectory.from_states(states)
    back = Trajectory.load_csv(traj.save_csv(tmp_path / "ego.csv"))
    assert len(back) == 100
    assert np.allclose(back.xy, traj.xy, atol=1e-6)
    xy, yaw = back.pose_at(states[40].time_s)
    assert np.allclose(xy, states[40].xy, atol=1e-5) and yaw == pytest.approx(states[40].yaw_rad, abs=1e-5)
    mid, _ = back.pose_at(0.5 * (states[40].time_s + states[41].time_s))
    assert np.allclose(mid, 0.5 * (states[40].xy + states[41].xy), atol=1e-5)
