"""Temporal fusion: the particle filter against dead reckoning, ambiguous fixes and outliers; env wiring."""

import math

import numpy as np
from gymnasium.utils.env_checker import check_env

import frames
from interfaces import Fix, Pose
from scenarios import load_scenario
from sim.env import CrossViewLoopEnv
from sim.fusion import FilterParams, ParticleFilter, Replace
from sim.odometry import PRESETS, OdometrySensor, true_motion
from tests.worlds import SMALL

DT = 0.1


def _l_route(speed=10.0):
    """True poses every 0.1 s: 150 m east, a 90 deg left turn of radius 15 m, 150 m north."""
    poses = []
    x, y = 0.0, 0.0
    step = speed * DT
    for _ in range(int(150 / step)):
        x += step
        poses.append((x, y, 0.0))
    arc = 0.5 * math.pi * 15.0
    for i in range(1, int(arc / step) + 1):
        a = i * step / 15.0
        poses.append((150.0 + 15.0 * math.sin(a), 15.0 - 15.0 * math.cos(a), a))
    x, y = poses[-1][:2]
    for _ in range(int(150 / step)):
        y += step
        poses.append((x, y, 0.5 * math.pi))
    return np.array(poses)


def _line_map(truth_xy, yaw, rng, half_len_m=15.0, sigma_lat_m=0.5, px=0.2, size=256):
    """A probability map that knows the lateral position but not the longitudinal one (a line along
    the road through the truth), and the argmax somewhere along it: the ambiguity of single fixes."""
    geo = frames.TileGeoref(tuple(truth_xy + rng.uniform(-3, 3, 2)), px, size, size)
    vv, uu = np.mgrid[0:size, 0:size]
    xy = geo.xy_from_uv(np.stack([uu.ravel(), vv.ravel()], 1).astype(float))
    d = xy - truth_xy
    lon = d @ frames.heading_vector(yaw)
    lat = d @ frames.heading_vector(yaw + math.pi / 2)
    m = np.exp(-0.5 * (lat / sigma_lat_m) ** 2) * (np.abs(lon) < half_len_m)
    m = (m / m.sum()).reshape(size, size).astype(np.float32)
    peak = truth_xy + frames.heading_vector(yaw) * rng.uniform(-half_len_m, half_len_m)
    return Fix(peak, yaw, 1.0, m, tile_geo=geo)


def _drive(fusion, poses, fix_every_m=10.0, seed=0, preset="consumer", fixes=True, make_fix=None):
    rng = np.random.default_rng(seed)
    odo = OdometrySensor(PRESETS[preset], np.random.default_rng(seed + 1))
    odo.reset()
    fusion.reset(Pose(poses[0, :2].copy(), float(poses[0, 2])), np.random.default_rng(seed + 2))
    since, errs = 0.0, []
    for p0, p1 in zip(poses[:-1], poses[1:]):
        inc = odo.measure(*true_motion(p0[:2], p0[2], p1[:2], p1[2], DT), DT)
        fusion.predict(inc, DT)
        since += inc.forward_m
        if fixes and since >= fix_every_m:
            since = 0.0
            fusion.update((make_fix or _line_map)(p1[:2], p1[2], rng))
        est = fusion.pose
        errs.append(frames.pose_errors(est.xy, est.yaw_rad, p1[:2], p1[2]))
    return np.array(errs)  # [N, 3] (longitudinal, lateral, heading deg)


def test_filter_with_perfect_odometry_and_no_fixes_dead_reckons_like_replace():
    poses = _l_route()
    pf = _drive(ParticleFilter(PRESETS["perfect"], FilterParams(n_particles=200)), poses, preset="perfect", fixes=False)
    rp = _drive(Replace(), poses, preset="perfect", fixes=False)
    assert np.abs(rp[:, :2]).max() < 0.05  # dead reckoning of perfect odometry (chords of the corner)
    # The filter's mean carries only its initial spread (0.3 m, 0.3 deg over 1000 particles).
    assert np.abs(pf[:, :2]).max() < 0.5


def test_filter_resolves_the_longitudinal_ambiguity_that_replace_leaves():
    poses = _l_route()
    n_first_leg = int(150 / 1.0)
    second = slice(n_first_leg + 40, None)  # after the turn
    rp = _drive(Replace(), poses)
    pf = _drive(ParticleFilter(PRESETS["consumer"]), poses)
    # Replace jumps to wherever each single fix's argmax lies along the road.
    assert np.median(np.abs(rp[second, 0])) > 4.0
    # The filter knows the lateral offset from every fix; after the turn, the first leg's lateral
    # constraint is the second leg's longitudinal one, carried across by the odometry.
    assert np.median(np.abs(pf[second, 0])) < 1.5
    assert np.median(np.abs(pf[:, 1])) < 0.5  # lateral stays tight throughout


def test_a_confident_fix_far_from_every_particle_does_not_move_the_estimate():
    pf = ParticleFilter(PRESETS["consumer"], FilterParams(init_sigma_m=3.0))
    pf.reset(Pose(np.array([0.0, 0.0]), 0.0), np.random.default_rng(0))
    before = pf.pose
    geo = frames.TileGeoref((0.0, 0.0), 0.2, 512, 512)
    m = np.zeros((512, 512), np.float32)
    u, v = np.round(geo.uv_from_xy([40.0, 40.0])).astype(int)
    m[v, u] = 1.0
    pf.update(Fix(np.array([40.0, 40.0]), 0.0, 1.0, m, tile_geo=geo))
    assert np.linalg.norm(pf.pose.xy - before.xy) < 0.1
    # ... while a fix inside the cloud pulls the estimate towards it. Prior N(0, 3 m), likelihood
    # 0.05 + 0.95 N(2 m, 1 m): the Gaussian part alone would move it 90 % of the way (1.8 m); its
    # evidence (0.95 * 0.1 * exp(-0.2) = 0.078) against the floor's 0.05 gives 1.8 * 0.078 / 0.128 = 1.1 m.
    target = before.xy + [2.0, 0.0]
    u, v = np.round(geo.uv_from_xy(target)).astype(int)
    m[:] = 0.0
    m[v, u] = 1.0
    pf.update(Fix(target, 0.0, 1.0, m, tile_geo=geo))
    assert 0.9 < pf.pose.xy[0] - before.xy[0] < 1.4


def test_a_run_of_fixes_that_miss_every_particle_cannot_drag_the_heading():
    """A fix is an inlier or an outlier as a whole: 30 fixes whose maps lie 8 m to the left of the truth
    (off every particle) with a heading 5 deg off leave the filter where dead reckoning puts it; with
    position and heading floored apart (``joint=False``) the same fixes turn the heading to theirs and
    the cloud drifts off the road."""
    poses = np.array([(float(i), 0.0, 0.0) for i in range(301)])  # 300 m east at 10 m/s

    def wrong(truth_xy, yaw, rng):
        geo = frames.TileGeoref(tuple(truth_xy), 0.2, 256, 256)
        m = np.zeros((256, 256), np.float32)
        u, v = np.round(geo.uv_from_xy(truth_xy + [0.0, 8.0])).astype(int)
        m[v, u] = 1.0
        return Fix(truth_xy + [0.0, 8.0], yaw - math.radians(5.0), 0.5, m, tile_geo=geo)

    dead = _drive(ParticleFilter(PRESETS["consumer"]), poses, fixes=False)[-1]
    joint = _drive(ParticleFilter(PRESETS["consumer"]), poses, make_fix=wrong)[-1]
    apart = _drive(ParticleFilter(PRESETS["consumer"], FilterParams(joint=False)), poses, make_fix=wrong)[-1]
    assert np.allclose(joint, dead, atol=0.01)
    assert abs(apart[2] - (-5.0)) < 1.0 and abs(apart[2] - dead[2]) > 2.0
    assert abs(apart[1]) > abs(dead[1]) + 5.0


def test_at_a_stop_the_filter_holds_its_heading_and_learns_the_gyro_bias():
    """A car cannot turn with its wheels at rest: 50 m east, a 60 s stop (a red light), 100 m east, no
    fixes. Integrating the gyro through the stop turns the heading by the bias times 60 s (the consumer
    gyro's bias is 0.05 deg/s: 3 deg, give or take the filter's own bias estimate); the zero angular
    rate update keeps the heading and weighs the particles' bias hypotheses by the readings, so that the
    drive after the stop drifts less too."""
    poses = [(float(i), 0.0, 0.0) for i in range(51)] + [(50.0, 0.0, 0.0)] * 600
    poses = np.array(poses + [(50.0 + i, 0.0, 0.0) for i in range(1, 101)])
    end_of_stop = 50 + 600 - 1  # errors[k] are after pose k + 1
    for seed in range(3):
        pf = ParticleFilter(PRESETS["consumer"])
        pf.reset(Pose(poses[0, :2], 0.0), np.random.default_rng(0))
        spread0 = float(np.std(np.degrees(pf.bias)))  # uniform over +-1.5 x the preset's bias
        held = _drive(pf, poses, seed=seed, fixes=False)  # resets it again, with its own generator
        spread = math.degrees(math.sqrt(pf.w @ (pf.bias - pf.w @ pf.bias) ** 2))
        drifted = _drive(ParticleFilter(PRESETS["consumer"], FilterParams(stopped_update=False)), poses, seed=seed,
                         fixes=False)
        assert abs(drifted[end_of_stop, 2]) > 1.5 and abs(held[end_of_stop, 2]) < 0.2
        assert spread < 0.6 * spread0  # the readings of the stop narrowed the bias hypotheses
        assert abs(held[-1, 1]) < 0.5 and abs(drifted[-1, 1]) > 3.0


def test_fixes_told_the_filters_own_heading_are_not_weighed_by_it():
    """Told the heading within +-1 deg of the filter's estimate (a range inside the heading Gaussian's
    2 deg), a fix answers with the filter's heading handed back: make_fusion leaves that term out, so
    the fix's heading no longer moves the weights; told +-6 deg, it does."""
    from sim.fusion import make_fusion

    narrow = make_fusion("filter", PRESETS["consumer"], 500, stated_rotation_deg=2.0)
    wide = make_fusion("filter", PRESETS["consumer"], 500, stated_rotation_deg=12.0)
    assert not narrow.p.weigh_heading and wide.p.weigh_heading
    assert make_fusion("filter", PRESETS["consumer"], 500).p.weigh_heading  # nothing stated: weighed
    geo = frames.TileGeoref((0.0, 0.0), 0.2, 128, 128)
    flat = np.full((128, 128), 1.0 / 128 ** 2, np.float32)
    for pf in (narrow, wide):
        pf.reset(Pose(np.zeros(2), 0.0), np.random.default_rng(0))
    a, b = (Fix(np.zeros(2), math.radians(d), 1.0, flat, tile_geo=geo) for d in (0.0, 4.0))
    assert np.array_equal(narrow.likelihood(a), narrow.likelihood(b))
    assert not np.allclose(wide.likelihood(a), wide.likelihood(b))


def test_zero_confidence_leaves_the_weights_unchanged():
    pf = ParticleFilter(PRESETS["consumer"])
    pf.reset(Pose(np.array([0.0, 0.0]), 0.0), np.random.default_rng(0))
    w = pf.w.copy()
    pf.update(Fix(np.array([0.5, 0.0]), 0.1, 0.0))
    assert np.allclose(pf.w, w, rtol=1e-12, atol=0)


def test_a_fix_is_weighed_by_its_map_whatever_its_confidence_unless_tempered():
    """The map is the likelihood: a weak-peaked fix (confidence 0.2, the seed's median) pulls the estimate
    as far as a confident one with the same map; ``temper`` (L ** c) makes it pull less."""
    fix = _line_map(np.array([0.0, 1.5]), 0.0, np.random.default_rng(4))  # 1.5 m to the left, anywhere along

    def pull(confidence, temper):
        pf = ParticleFilter(PRESETS["consumer"], FilterParams(init_sigma_m=2.0, temper=temper))
        pf.reset(Pose(np.array([0.0, 0.0]), 0.0), np.random.default_rng(0))
        pf.update(Fix(fix.xy, 0.0, confidence, fix.prob, tile_geo=fix.tile_geo))
        return pf.pose.xy[1]

    assert pull(0.2, False) == pull(1.0, False) > 0.8
    assert 0.05 < pull(0.2, True) < 0.5 * pull(1.0, True)


def test_a_fix_that_states_its_maps_smoothing_is_smoothed_by_it():
    """A one-pixel map 1 m east of the truth: smoothed by the filter's 1 m it still reaches particles at the
    truth; by the fix's own 0.3 m (a sharper map, localizer.combined) hardly; fix_map_sigma=False ignores it."""
    geo = frames.TileGeoref((0.0, 0.0), 0.2, 101, 101)
    prob = np.zeros((101, 101), np.float32)
    u, v = np.round(geo.uv_from_xy(np.array([1.0, 0.0]))).astype(int)
    prob[v, u] = 1.0

    def at_truth(sigma, **params):
        pf = ParticleFilter(PRESETS["consumer"], FilterParams(init_sigma_m=0.01, **params))
        pf.reset(Pose(np.array([0.0, 0.0]), 0.0), np.random.default_rng(0))
        fix = Fix(np.array([1.0, 0.0]), 0.0, 1.0, prob, tile_geo=geo, map_sigma_m=sigma)
        return float(np.median(pf._position_inlier(fix)))

    assert at_truth(None) == at_truth(0.3, fix_map_sigma=False) == at_truth(1.0) > 0.5
    assert at_truth(0.3) < 0.01


def test_filter_env_takes_a_map_in_its_action_and_passes_the_checker():
    env = CrossViewLoopEnv(load_scenario("default").with_world(SMALL).replace(
        route={"length_m": 200.0}, localization={"every_m": 5.0, "fusion": "filter", "particles": 200}))
    try:
        check_env(env, skip_render_check=True)
        obs, info = env.reset(seed=3)
        moved = False
        for _ in range(200):
            prob = None
            if obs["fix_due"]:
                geo = info["tile_geo"]
                truth = np.array(info["true_pose"][:2])
                prob = np.zeros(obs["tile"].shape[:2], np.float32)
                u, v = np.round(geo.uv_from_xy(truth + [0.0, 1.0])).astype(int)  # the truth + 1 m north
                prob[v, u] = 1.0
                moved = True
            d = np.array(info["true_pose"][:2]) - obs["prior"][:2]
            action = env.make_action([*d, 0.0, 1.0], prob, map_sigma_m=0.7)
            if prob is not None:
                assert action["map_sigma_m"][0] == np.float32(0.7)
            obs, _r, term, trunc, info = env.step(action)
            if term or trunc:
                break
        assert moved
        # The map says 1 m north of the truth; the filter sits between it and the odometry.
        est = np.array(info["estimate"][:2])
        assert 0.2 < est[1] - info["true_pose"][1] < 1.2
    finally:
        env.close()


def test_the_filter_weighs_fixes_that_replace_would_reject():
    counts = {}
    for fusion in ("replace", "filter"):
        sc = load_scenario("default").with_world(SMALL).replace(
            route={"length_m": 150.0},
            localization={"every_m": 10.0, "fusion": fusion, "particles": 100, "confidence_threshold": 0.2})
        env = CrossViewLoopEnv(sc, images="on_fix")
        try:
            obs, info = env.reset(seed=1)
            for _ in range(300):
                d = np.array(info["true_pose"][:2]) - obs["prior"][:2]
                obs, _r, term, trunc, info = env.step(env.make_action([*d, 0.0, 0.1]))  # confidence 0.1 < 0.2
                if term or trunc:
                    break
            counts[fusion] = env.core.counts
        finally:
            env.close()
    assert counts["replace"].attempted > 5 and counts["replace"].accepted == 0
    assert counts["filter"].accepted == counts["filter"].attempted > 5
