"""The gymnasium environment: checker, seeded rollouts, async vectorisation, error conventions."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import frames
import sim  # noqa: F401  (registers CrossViewLoop-v0)
from scenarios import load_scenario
from sim.env import CrossViewLoopEnv
from tests.worlds import SMALL

# The "replace" fusion (its action is the fix itself); the filter env is tested in test_fusion.py.
SHORT = load_scenario("default").with_world(SMALL).replace(route={"length_m": 250.0},
                                                           localization={"every_m": 5.0, "fusion": "replace"})


@pytest.fixture(scope="module")
def env():
    e = CrossViewLoopEnv(SHORT)
    yield e
    e.close()


def test_registered_and_passes_the_checker(env):
    assert "CrossViewLoop-v0" in gym.registry
    check_env(env, skip_render_check=True)


def _rollout(env, seed, n=40):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(n):
        a = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-0.05, 0.05), rng.uniform(0, 1)], np.float32)
        obs, r, term, trunc, info = env.step(a)
        trace.append((obs["ground"].tobytes(), obs["tile"].tobytes(), obs["prior"].tobytes(), r, info["lateral_m"]))
        if term or trunc:
            break
    return trace


def test_two_envs_with_one_seed_give_identical_rollouts():
    a = CrossViewLoopEnv(SHORT)
    ra = _rollout(a, 11)
    a.close()  # libsumo: one simulation per process, so the two envs run one after the other
    b = CrossViewLoopEnv(SHORT)
    rb = _rollout(b, 11)
    rc = _rollout(b, 12)
    b.close()
    assert ra == rb
    assert ra != rc


def test_async_vector_env_runs_one_sumo_per_process():
    envs = gym.make_vec("CrossViewLoop-v0", num_envs=2, vectorization_mode="async", scenario=SHORT, images="on_fix")
    try:
        obs, infos = envs.reset(seed=[1, 2])
        for _ in range(20):
            obs, r, term, trunc, infos = envs.step(np.zeros((2, 4), np.float32))
        assert obs["prior"].shape == (2, 3)
        assert not np.allclose(obs["prior"][0], obs["prior"][1])  # two independent simulations
        assert np.all(r <= 0.0)
    finally:
        envs.close()


def _until_fix(env, seed: int):
    """Reset with ``seed`` and step with no correction until a fix is due: (observation, info)."""
    obs, info = env.reset(seed=seed)
    while not obs["fix_due"]:
        obs, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        assert not (term or trunc), "the episode ended before a fix was due"
    return obs, info


def test_a_sideways_fix_is_reported_as_lateral(env):
    obs, info = _until_fix(env, seed=3)
    tx, ty, tyaw = info["true_pose"]
    prior = obs["prior"]
    left = np.array([-math.sin(tyaw), math.cos(tyaw)])
    target = np.array([tx, ty]) + 2.0 * left  # 2 m to the left of the true heading
    a = np.array([*(target - prior[:2]), frames.wrap_pi(tyaw - prior[2]), 1.0], np.float32)
    obs, _, _, _, info = env.step(a)
    assert info["fix_applied"] is True
    assert info["lateral_m"] == pytest.approx(2.0, abs=0.05)
    assert abs(info["longitudinal_m"]) < 0.05


def test_a_fix_below_the_threshold_is_rejected(env):
    obs, info = env.reset(seed=4)
    while not obs["fix_due"]:
        obs, _, _, _, info = env.step(np.zeros(4, np.float32))
    before = obs["prior"].copy()
    obs, _, _, _, info = env.step(np.array([5.0, 5.0, 0.0, 0.0], np.float32))
    assert info["fix_applied"] is False
    assert np.linalg.norm(obs["prior"][:2] - before[:2]) < 3.0  # moved by odometry only


def _fix_tiles(env, seed, n=3):
    """(prior, tile georeference, tile) of the first ``n`` fixes."""
    obs, info = env.reset(seed=seed)
    out = []
    while len(out) < n:
        obs, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        assert not (term or trunc)
        if obs["fix_due"]:
            out.append((obs["prior"][:2].astype(float), info["tile_geo"], obs["tile"]))
    return out


def test_the_tile_is_centred_on_a_world_grid_near_the_prior(env):
    """The localizers' maps have cells fixed in the world, not at the prior (see sim.loop)."""
    step = env.scenario.sensors.tile_snap_m
    assert step == pytest.approx(0.8)
    for prior, geo, tile in _fix_tiles(env, 5):
        c = np.asarray(geo.center_xy)
        assert np.allclose(c / step, np.round(c / step), atol=1e-6) and np.abs(c - prior).max() <= step / 2 + 1e-6
        assert np.array_equal(tile, env.core.satellite.tile(c, tile.shape[0], geo.m_per_px)[0])
    env.close()  # one libsumo per process; the fixture's next reset starts its own again
    e = CrossViewLoopEnv(SHORT.replace(sensors={"tile_snap_m": 0.0}))
    try:
        assert all(np.allclose(geo.center_xy, prior) for prior, geo, _ in _fix_tiles(e, 5))
    finally:
        e.close()


def test_the_observation_carries_what_a_localizer_query_needs(env):
    """A gym user builds the localizer's Query from the observation alone; it is the loop core's own request."""
    import dataclasses

    obs, _ = _until_fix(env, seed=3)
    mine, core = CrossViewLoopEnv.query(obs), env.core.query(env._last)
    for f in dataclasses.fields(core):
        a, b = getattr(mine, f.name), getattr(core, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f.name
        else:
            assert a == b, f.name
    assert mine.intrinsics.width == obs["ground"].shape[1] and mine.mount.height_m == pytest.approx(1.65)
