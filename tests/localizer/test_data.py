"""Training pairs (localizer.data): the target is the truth seen from the prior, the stream is a pure
function of the seed and resumes from its state, runs come from one (world, time)."""

import dataclasses
import math

import numpy as np
import pytest
import torch

import frames
from localizer.data import PairGenerator, render_pair, to_batch
from localizer.inputs import to_world_frame
from localizer.model import CPU
from tests.worlds import SMALL

CFG = dataclasses.replace(CPU, ground_hw=(32, 128), sat_px=64)


def test_a_pair_states_the_truth_relative_to_its_prior(flat_pair):
    cam, sat, xy, yaw = flat_pair
    ground, tile, K, yaw0, target = render_pair(CFG, cam, sat, (xy[0], xy[1], yaw), (4.0, -3.0, 7.0),
                                                np.random.default_rng(0))
    assert ground.shape == (32, 128, 3) and tile.shape == (64, 64, 3)
    assert yaw0 == pytest.approx(frames.wrap_pi(yaw + math.radians(7.0)))
    assert target[0] == pytest.approx(-7.0)  # true yaw - prior yaw [deg]
    prior = np.asarray(xy) + frames.rot2(yaw) @ np.array([4.0, -3.0])  # 4 m ahead, 3 m right of the truth
    assert np.allclose(target[1:], np.asarray(xy) - prior, atol=1e-5)
    b = to_batch([(ground, tile, K, yaw0, target)] * 2)
    assert b.ground.shape == (2, 3, 32, 128) and b.sat.shape == (2, 3, 64, 64) and float(b.ground.max()) <= 1.0
    assert float(b.K[0, 0, 0]) == pytest.approx(cam.K.fx * 128 / cam.K.width)


def test_the_stream_is_the_seed_s_and_resumes_from_its_state():
    a = PairGenerator(CFG, [SMALL], seed=3, run=2)
    first = a.batch(3)
    state = a.state()
    rest = a.batch(2)
    b = PairGenerator(CFG, [SMALL], seed=3, run=2)
    assert torch.equal(b.batch(3).target, first.target)
    c = PairGenerator(CFG, [SMALL], seed=99, run=2)
    c.restore(state)
    again = c.batch(2)
    assert torch.equal(again.target, rest.target) and torch.equal(again.ground, rest.ground)
    for t in (first.target, rest.target):
        assert float(t[:, 0].abs().max()) <= 10.0 and float(t[:, 1:].abs().max()) <= 20.0 * math.sqrt(2) + 1e-4


def test_a_share_of_priors_has_its_heading_near_the_truth():
    """``rot_near_share`` of the priors lie within +-``rot_near_deg`` of the truth's heading, the rest within the
    full +-10 deg; the translation prior keeps its +-20 m."""
    def headings(share):
        g = PairGenerator(CFG, [SMALL], seed=5, run=64, rot_near_share=share, rot_near_deg=2.0)
        return np.array([g.sample()[4] for _ in range(40)])

    near, mixed, full = headings(1.0), headings(0.5), headings(0.0)
    assert np.abs(near[:, 0]).max() <= 2.0 and np.abs(full[:, 0]).max() > 5.0
    within = np.abs(mixed[:, 0]) <= 2.0
    assert 16 <= within.sum() <= 34  # about 60 % (half drawn near, a fifth of the rest within +-2 deg by chance)
    assert np.abs(mixed[:, 0]).max() > 5.0
    assert float(np.abs(mixed[:, 1:]).max()) > 10.0  # the translation prior keeps its +-20 m


def test_a_run_of_samples_comes_from_one_world_and_time():
    g = PairGenerator(CFG, [SMALL, "grid:seed=6,blocks=2,block_m=100"], seed=0, run=3)
    held = [g._sensors() for _ in range(6)]
    assert held[0] is held[1] is held[2] and held[3] is held[4] is held[5]
    assert len(g._built) == 1  # one pair held at a time


def test_a_pool_mixes_pairs_within_a_batch_holds_only_its_own_and_resumes():
    worlds = [SMALL, "grid:seed=6,blocks=2,block_m=100"]
    g = PairGenerator(CFG, worlds, seed=1, run=4, pool=2)
    held = [g._sensors() for _ in range(8)]
    assert len({id(h) for h in held[:4]}) == 2  # the first draws alternate between the two slots
    assert len(g._built) <= 2 and all(s[2] >= 0 for s in g.state()["slots"])
    state = g.state()
    a = g.batch(3)
    h = PairGenerator(CFG, worlds, seed=7, run=4, pool=2)
    h.restore(state)
    b = h.batch(3)
    assert torch.equal(a.target, b.target) and torch.equal(a.sat, b.sat)
    with pytest.raises(ValueError, match="pool 0"):
        PairGenerator(CFG, worlds, pool=0)


@pytest.mark.parametrize("tile_frame", ["world", "prior"])
def test_a_pose_gives_the_model_the_same_input_in_training_and_in_serving(flat_pair, tile_frame):
    """A training pair and the query the loop or eval hands the localizer for the same pose and rendering seed
    are the same model input, tile and prior yaw included (one path: localizer.inputs), in either tile frame."""
    from localizer.base import Query
    from localizer.model import SeedModel
    from localizer.query_splits import QUERY_TILE_M_PER_PX, query_tile_px
    from localizer.seed import SeedLocalizer

    cfg = dataclasses.replace(CPU, tile_frame=tile_frame)
    cam, sat, xy, yaw = flat_pair
    offset = (4.0, -3.0, 7.0)
    b = to_batch([render_pair(cfg, cam, sat, (xy[0], xy[1], yaw), offset, np.random.default_rng(5))])
    prior = np.asarray(xy) + frames.rot2(yaw) @ np.array(offset[:2])
    prior_yaw = float(frames.wrap_pi(yaw + math.radians(offset[2])))
    tile, geo = sat.tile(prior, query_tile_px(20.0), QUERY_TILE_M_PER_PX)
    q = Query(cam.render(xy, yaw, rng=np.random.default_rng(5)).image, tile, geo, prior, prior_yaw, cam.K,
              cam.mount, search_range_m=40.0, rotation_range_deg=20.0)
    ground, sat_in, K, turn, yaw0 = SeedLocalizer(SeedModel(cfg))._inputs(q)
    assert torch.equal(ground, b.ground) and torch.equal(sat_in, b.sat) and torch.equal(K, b.K)
    assert b.sat.shape[-1] == CPU.sat_px
    assert yaw0 == pytest.approx(float(b.yaw0[0]), abs=1e-6)
    assert (turn == 0.0) == (tile_frame == "world")
    # The target is the truth's offset in the model's frame: back in the world it is the truth less the prior.
    _, t = to_world_frame(turn, 0.0, b.target[0, 1:].numpy())
    assert np.allclose(t, np.asarray(xy) - prior, atol=1e-4)


def test_a_prior_of_the_true_heading_draws_the_same_stream(flat_pair):
    """The 2-DoF warm-up (TrainConfig.warmup_2dof_steps) sets rot_deg to 0 for a while: the priors' headings are
    then the truth's, and every other draw is what it would have been, so a resumed run stays exact."""
    a = PairGenerator(CFG, [SMALL], seed=4, run=8)
    b = PairGenerator(CFG, [SMALL], seed=4, run=8)
    a.rot_deg = 0.0
    warm, plain = a.batch(2), b.batch(2)
    assert torch.equal(warm.target[:, 0], torch.zeros(2)) and bool((plain.target[:, 0] != 0).all())
    assert torch.equal(warm.target[:, 1:], plain.target[:, 1:])
    a.rot_deg = 10.0
    assert torch.equal(a.batch(2).target, b.batch(2).target)
