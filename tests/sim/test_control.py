"""Closed-control mode: the route's lane chain, highway-env's controllers on the estimate, events."""

import numpy as np
import pytest

import frames
from benchmarks.run import run_episode
from scenarios import load_scenario
from sim.control import RouteFollower, on_road, route_lane_pieces
from sim.traffic import plan_route
from tests.worlds import SMALL


def _closed(length_m=500.0, **loc):
    return load_scenario("default").replace(route={"length_m": length_m}, control={"mode": "closed"},
                                            localization=loc or {})


def test_the_route_chain_is_continuous_and_on_the_road(small_world):
    route = plan_route(small_world.network, 600.0, np.random.default_rng(2))
    pieces, internal, width = route_lane_pieces(small_world.network, route)
    assert any(internal) and not all(internal)
    gaps = [np.linalg.norm(a[-1] - b[0]) for a, b in zip(pieces, pieces[1:])]
    assert max(gaps) < 0.5
    pts = np.concatenate(pieces)
    assert np.mean([on_road(small_world, p) for p in pts]) > 0.98
    assert sum(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in pieces) >= route.length_m
    assert 2.5 < width < 4.0


def test_follower_lateral_is_positive_to_the_left_of_the_lane(small_world):
    route = plan_route(small_world.network, 300.0, np.random.default_rng(3))
    pieces, internal, width = route_lane_pieces(small_world.network, route)
    f = RouteFollower(pieces, width, internal=internal)
    p = pieces[0]
    t = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    yaw = float(np.arctan2(t[1], t[0]))
    start = p[0] + 5.0 * t
    f.reset(start + 1.0 * frames.heading_vector(yaw + np.pi / 2), yaw, 0.0, 10.0)
    s, lat = f.truth_on_route()
    assert lat == pytest.approx(1.0, abs=0.05)
    assert s == pytest.approx(5.0, abs=0.5)
    f.reset(start - 1.0 * frames.heading_vector(yaw + np.pi / 2), yaw, 0.0, 10.0)
    assert f.truth_on_route()[1] == pytest.approx(-1.0, abs=0.05)
    # Steering by an estimate that sits 1 m left of the truth drives the truth to the right.
    f.reset(start, yaw, 8.0, 8.0)
    for _ in range(30):
        xy, h, v = f.true_pose()
        f.step(xy + 1.0 * frames.heading_vector(h + np.pi / 2), h, v)
    assert f.truth_on_route()[1] < -0.5


def _stop_and_wait(f: RouteFollower, start, yaw, stop_at_m: float, steps: int):
    """Drive towards a stop ``stop_at_m`` ahead by an estimate 0.3 m right of the truth, then wait there.
    Like the loop's: the speed the controller is told is the wheel encoders' (0 below 1 mm/s, as
    sim.odometry) and the estimate does not move while they stand. Returns the truth's yaw at each step."""
    f.reset(start, yaw, 5.0, 8.0)
    yaws, est = [], None
    for _ in range(steps):
        xy, h, v = f.true_pose()
        v = v if v >= 1e-3 else 0.0
        if est is None or v > 0.0:
            est = (xy - 0.3 * frames.heading_vector(h + np.pi / 2), h)
        f.step(*est, v, stop_in_m=stop_at_m - float(np.linalg.norm(xy - start)))
        yaws.append(f.true_pose()[1])
    return np.unwrap(yaws)


def test_the_junction_before_a_point_of_the_chain_and_its_turn():
    # 30 m east, a left quarter circle of radius 10 m (a junction interior), 30 m north
    arc = np.array([[30.0 + 10.0 * np.sin(a), 10.0 - 10.0 * np.cos(a)] for a in np.linspace(0, np.pi / 2, 16)])
    pieces = [np.array([[0.0, 0.0], [30.0, 0.0]]), arc, np.array([[40.0, 10.0], [40.0, 40.0]])]
    f = RouteFollower(pieces, 3.2, internal=[False, True, False])
    exit_m = f.offsets[2]
    assert f.junction_before(10.0) is None
    after, turn = f.junction_before(exit_m + 12.0)
    assert after == pytest.approx(12.0, abs=1e-6)
    assert turn == pytest.approx(90.0, abs=3.0)  # + left
    assert f.junction_before(f.offsets[1] + 2.0)[0] < 0.0  # inside it
    mirrored = RouteFollower([p * [1.0, -1.0] for p in pieces], 3.2, internal=[False, True, False])
    assert mirrored.junction_before(exit_m + 12.0)[1] == pytest.approx(-90.0, abs=3.0)


def test_a_car_asked_to_stop_stands_still_instead_of_creeping_at_full_lock(small_world):
    route = plan_route(small_world.network, 300.0, np.random.default_rng(3))
    pieces, internal, width = route_lane_pieces(small_world.network, route)
    p = pieces[0]
    t = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    yaw = float(np.arctan2(t[1], t[0]))
    start = p[0] + 2.0 * t
    f = RouteFollower(pieces, width, internal=internal)
    held = _stop_and_wait(f, start, yaw, 6.0, 300)  # stopped well within 10 s, then waits (a red light)
    assert f.true_pose()[2] == 0.0
    assert np.degrees(np.ptp(held[-150:])) < 1e-9  # the last 15 s: not the slightest turn
    f.HOLD_MPS = 0.0  # without the brake hold the truth creeps on below the encoders' resolution, turning
    crept = _stop_and_wait(f, start, yaw, 6.0, 300)
    assert np.degrees(np.ptp(crept[-150:])) > 0.1


def test_closed_control_with_the_truth_drives_the_route_and_odometry_alone_leaves_the_road():
    from localizer.base import Fix, Privileged

    class Truth(Privileged):
        name = "truth"

        def localize_with_truth(self, q, truth):
            return Fix(np.asarray(truth.xy, float), float(truth.yaw_rad), 1.0)

    good = run_episode(_closed().with_world(SMALL), Truth(), seed=1, progress=False)
    assert good["complete"] and good["control_mode"] == "closed"
    assert not good["control"]["off_road"]
    assert good["distance_m"] > 480.0
    assert good["control"]["lane_offset_m"]["p95"] < 0.7
    poor = load_scenario("default").replace(route={"length_m": 500.0}, control={"mode": "closed"},
                                            odometry={"preset": "poor"})
    lost = run_episode(poor.with_world(SMALL), "odometry", seed=1, progress=False)
    assert lost["control"]["off_road"]  # terminated: the episode ends where the ego left the road
    assert lost["distance_m"] < 0.8 * good["distance_m"]
    c = lost["control"]
    assert c["lane_departures"] >= 1
    # one record per departure, its steps and worst offset (a wheel over the edge: beyond 0.7 m here)
    assert len(c["departures"]) == c["lane_departures"]
    assert sum(d["steps"] for d in c["departures"]) == c["departed_steps"]
    assert all(abs(d["max_offset_m"]) > 0.5 for d in c["departures"])
    first = c["departures"][0]
    assert 0.0 < first["distance_m"] <= first["until_m"] <= lost["distance_m"]
    assert np.hypot(first["longitudinal_m"], first["lateral_m"]) > 0.3  # odometry alone: the estimate was off
    assert len(good["control"]["departures"]) == good["control"]["lane_departures"]
    from benchmarks.outputs import report  # report.md lists them, one row each

    rows = [ln for ln in report(lost).splitlines() if ln.startswith("| ") and ln.split("|")[1].strip().endswith(" m")
            and "began" not in ln]
    assert [float(ln.split("|")[1].split()[0]) for ln in rows] == [round(d["distance_m"], 1) for d in c["departures"]]


def test_sumo_ego_follows_the_true_pose_in_closed_mode():
    from sim.env import CrossViewLoopEnv

    env = CrossViewLoopEnv(_closed(300.0).with_world(SMALL), images="on_fix")
    try:
        env.reset(seed=4)
        for _ in range(60):
            _obs, _r, term, _trunc, info = env.step(env.make_action(np.zeros(4)))
        sumo_xy = env.core.sim.ego().xy
        assert np.linalg.norm(sumo_xy - np.array(info["true_pose"][:2])) < 0.05
        assert info["control"]["route_progress_m"] > 20.0
    finally:
        env.close()


def test_closed_control_run_records_the_lane_offset_in_rerun(tmp_path):
    from benchmarks.rrlog import read_scalars

    s = run_episode(_closed(150.0, fusion="filter", particles=200).with_world(SMALL), "oracle", seed=2, out=tmp_path,
                    progress=False)
    series = read_scalars(tmp_path / "run.rrd")
    assert len(series["/control/lane_offset_m"]) > 50
    assert s["control"]["lane_offset_m"]["max"] == pytest.approx(
        max(abs(v) for _, v in series["/control/lane_offset_m"]), abs=1e-3
    )
    assert "lane_offset_m" in (tmp_path / "series.csv").read_text().splitlines()[0]


@pytest.mark.parametrize("route_seed", [2, 8])
def test_steering_by_the_truth_keeps_a_wheel_inside_the_lane_through_junction_turns(small_world, route_seed):
    """With a perfect estimate the controller must not cause a departure itself, nor eat much of the
    margin an estimate's error needs: out of the grid's tight junction arcs (radius ~6 m, some right
    turns ~2 m) the truth stays within 0.25 m of the lane centre on the lane pieces (highway-env's own
    steering law: 0.33 and 0.45 m on these routes) and within the departure margin (0.7 m) throughout."""
    route = plan_route(small_world.network, 600.0, np.random.default_rng(route_seed))
    pieces, internal, width = route_lane_pieces(small_world.network, route)
    assert any(internal)
    f = RouteFollower(pieces, width, internal=internal)
    d = pieces[0][1] - pieces[0][0]
    f.reset(pieces[0][0], float(np.arctan2(d[1], d[0])), 0.0, 12.0)
    lats, on_lane, s = [], [], 0.0
    for _ in range(1500):
        f.step(*f.true_pose())
        s, lat = f.truth_on_route()
        lats.append(abs(lat))
        on_lane.append(not f.internal[f.k_true])
        if f.reached_end(s):
            break
    assert s > 0.95 * f.length_m
    assert max(lats) < 0.5 * (width - 1.8)
    assert max(a for a, lane in zip(lats, on_lane) if lane) < 0.25


def test_turn_points_are_the_turning_junctions_of_the_route(small_world):
    from sim.control import route_turn_points

    route = plan_route(small_world.network, 600.0, np.random.default_rng(2))
    pieces, internal, _ = route_lane_pieces(small_world.network, route)
    pts = route_turn_points(pieces, internal, 30.0)
    assert len(pts) > 0 and len(route_turn_points(pieces, internal, 181.0)) == 0
    assert np.linalg.norm(np.diff(pts, axis=0), axis=1).min() <= 1.0 + 1e-9
    inner = np.concatenate([p for p, j in zip(pieces, internal) if j])
    outer = np.concatenate([p for p, j in zip(pieces, internal) if not j])
    # On the junction interiors (their points or between them), none out on the lanes between junctions.
    to_inner = np.min(np.linalg.norm(pts[:, None] - inner[None], axis=2), axis=1)
    assert to_inner.max() < 10.0
    far_out = outer[np.min(np.linalg.norm(outer[:, None] - inner[None], axis=2), axis=1) > 15.0]
    assert len(far_out) and np.min(np.linalg.norm(far_out[:, None] - pts[None], axis=2)) > 10.0


def test_fixes_come_more_often_near_turns_when_asked(small_world):
    """``localization.turn_every_m``: within ``turn_within_m`` of a turning junction the fixes come at that
    spacing, elsewhere at ``every_m``; off, the spacing is ``every_m`` everywhere."""
    from sim.control import route_turn_points
    from sim.loop import LoopCore

    def fixes(**loc):
        sc = load_scenario("default").replace(
            route={"length_m": 400.0},
            traffic={"density_per_lane_km": 0.0},
            localization={"every_m": 10.0, "fusion": "replace", **loc},
        )
        core = LoopCore(sc, world=small_world, images="on_fix")
        obs, _ = core.reset(np.random.default_rng(4))
        pieces, internal, _ = route_lane_pieces(small_world.network, core.route)
        turns = route_turn_points(pieces, internal, 30.0)
        at, since = [], 0.0
        try:
            for _ in range(5000):
                obs, info, done = core.step(None)
                since += abs(obs.odometry.forward_m)
                if obs.fix_due:
                    near = np.min(np.linalg.norm(turns - obs.prior.xy, axis=1)) <= 8.0
                    at.append((since, near))
                    since = 0.0
                if done:
                    break
        finally:
            core.close()
        return at

    plain, dense = fixes(), fixes(turn_every_m=3.0, turn_within_m=8.0)
    assert len(dense) > len(plain) + 3
    step = 1.2  # the ego moves up to ~1.1 m a step: a fix is due on the first step at or past its spacing
    assert all(10.0 <= d <= 10.0 + step for d, _ in plain[1:])
    near = [d for d, n in dense[1:] if n]
    assert near and 3.0 <= min(near) and np.median(near) < 3.0 + step
    assert all(d <= 10.0 + step for d, _ in dense[1:]) and any(d >= 10.0 for d, n in dense[1:] if not n)
