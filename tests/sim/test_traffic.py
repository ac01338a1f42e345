"""libsumo in-process: routes, determinism, close / restart, external driving."""

import numpy as np
import pytest

import frames
from errors import RouteError, SimulationError
from sim.traffic import TrafficSim, plan_route
from tests.worlds import drive


def test_route_of_requested_length_uses_no_edge_twice(small_world):
    r = plan_route(small_world.network, 800.0, np.random.default_rng(0))
    assert r.length_m >= 800.0 and len(set(r.edges)) == len(r.edges)


def test_five_km_route_on_a_mid_size_world():
    from sim.network import build_net_file, load_network
    from sim.spec import parse_world_spec

    net = load_network(build_net_file(parse_world_spec("grid:seed=1")))
    r = plan_route(net, 5000.0, np.random.default_rng(0))
    assert r.length_m >= 5000.0


def test_route_longer_than_the_network_allows(small_world):
    with pytest.raises(RouteError, match="longest this network allows"):
        plan_route(small_world.network, 50_000.0, np.random.default_rng(0), tries=20)


def test_run_close_restart_is_deterministic(small_world):
    r = plan_route(small_world.network, 600.0, np.random.default_rng(1))
    sim = TrafficSim(small_world.network, r, seed=4, density=10.0)
    a = drive(sim, 150)
    assert sim.n_background > 0
    sim.close()
    with pytest.raises(SimulationError, match="closed"):
        sim.ego()
    sim.start()
    b = drive(sim, 150)
    sim.close()
    assert all(np.array_equal(x.xy, y.xy) and x.yaw_rad == y.yaw_rad for x, y in zip(a, b))
    assert a[-1].distance_m > 10.0  # it moved


def test_other_seed_gives_other_traffic(small_world):
    r = plan_route(small_world.network, 600.0, np.random.default_rng(1))
    with TrafficSim(small_world.network, r, seed=1, density=10.0) as s1:
        drive(s1, 50)
        b1 = s1.traffic_around(1000.0).boxes
    with TrafficSim(small_world.network, r, seed=2, density=10.0) as s2:
        drive(s2, 50)
        b2 = s2.traffic_around(1000.0).boxes
    assert b1.shape != b2.shape or not np.allclose(b1, b2)


def test_a_second_simulation_closes_the_first(small_world):
    r = plan_route(small_world.network, 400.0, np.random.default_rng(2))
    first = TrafficSim(small_world.network, r, seed=0)
    second = TrafficSim(small_world.network, r, seed=0)
    with pytest.raises(SimulationError):
        first.step()
    assert second.step()
    second.close()


def test_ego_pose_is_the_geometric_centre_on_its_lane(small_world):
    r = plan_route(small_world.network, 400.0, np.random.default_rng(3))
    with TrafficSim(small_world.network, r, seed=0, density=0.0) as sim:
        s = drive(sim, 80)[-1]
        import libsumo

        front = np.array(libsumo.vehicle.getPosition("ego"))
        length = libsumo.vehicle.getLength("ego")
        assert np.allclose(s.xy + length / 2 * frames.heading_vector(s.yaw_rad), front)
        # On its lane: the centre lies within half a lane width of the lane's centreline.
        lane = small_world.network.edges[s.edge].lanes[0]
        seg = lane.shape
        def dist(a, b, p):
            t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            return np.linalg.norm(a + t * (b - a) - p)

        d = min(dist(seg[i], seg[i + 1], s.xy) for i in range(len(seg) - 1))
        assert d < lane.width_m / 2


def test_a_lane_change_moves_the_ego_sideways_over_time_not_in_one_jump():
    """The highway roundabout's route changes lanes right after junctions (SUMO's default: jumps of 2.4
    and 4.0 m in one step, which the odometry cannot see); with --lanechange.duration the ego slides across."""
    import libsumo

    from sim.world import build_world

    net = build_world("highway:layout=roundabout,seed=3").network
    route = plan_route(net, 300.0, np.random.default_rng(0))
    with TrafficSim(net, route, seed=1, density=0.0, ego_speed_mps=10.0) as sim:
        prev, side, lanes, sliding = sim.ego(), [], set(), False
        while sim.step():
            s = sim.ego()
            step = s.xy - prev.xy
            side.append(abs(float(step @ frames.heading_vector(prev.yaw_rad + np.pi / 2))))
            lanes.add(libsumo.vehicle.getLaneID("ego"))
            sliding |= abs(libsumo.vehicle.getLateralLanePosition("ego")) > 0.5
            prev = s
    assert max(side) < 1.0  # junctions' kinks aside, no step moves it sideways by a lane
    assert {"se_ex_0", "se_ex_1"} <= lanes and sliding  # it did change lanes, off its lane's centre on the way


def test_external_driving_places_the_ego_exactly(small_world):
    r = plan_route(small_world.network, 400.0, np.random.default_rng(3))
    with TrafficSim(small_world.network, r, seed=0, density=0.0) as sim:
        s = drive(sim, 30)[-1]
        target = s.xy + 3.0 * frames.heading_vector(s.yaw_rad) + np.array([0.3, -0.2])
        sim.move_ego(target, s.yaw_rad + 0.05, speed_mps=0.0)
        sim.step()
        e = sim.ego()
        assert np.allclose(e.xy, target, atol=1e-6)
        assert e.yaw_rad == pytest.approx(s.yaw_rad + 0.05, abs=1e-6)
