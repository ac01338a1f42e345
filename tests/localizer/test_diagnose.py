"""The training-health diagnostic: on features that match, every level's landscape peaks at the truth;
on random features it does not; a bad checkpoint is a one-line error."""

import dataclasses
import math

import cv2
import numpy as np
import pytest
import torch

import frames
from localizer.diagnose import diagnose, main, poses_from
from localizer.model import CPU, SeedModel
from localizer.projection import camera_matrices, scale_intrinsics
from tests.localizer.test_lm import Pyramid


class TakeGP(torch.nn.Module):
    """Stands in for a decoder lift: passes the level's own GP features (the last 3 channels) on."""

    def forward(self, x):
        return x[:, -3:]


class Still(torch.nn.Module):
    """Stands in for a pose optimizer that has learnt nothing: a zero update."""

    def forward(self, residual, mask=None):
        return residual.new_zeros(residual.shape[0], 3)


def _matched():
    """A seed model whose features are colour pyramids on both branches (they match on a flat world
    seen at one time) and whose synthesis is geometry projection alone."""
    m = SeedModel(dataclasses.replace(CPU, use_uncertainty=False))  # the pyramids have no U map
    m.ground_net, m.sat_net, m.attention = Pyramid(), Pyramid(sat=True), None
    m.lift = torch.nn.ModuleDict({"4": TakeGP(), "2": TakeGP()})
    m.optimizers = torch.nn.ModuleDict({str(lv): Still() for lv in (8, 4, 2)})
    return m.eval()


def _batch(flat_pair, cfg):
    cam, sat, xy, yaw = flat_pair
    ground = cv2.resize(cam.render(xy, yaw).image, cfg.ground_hw[::-1], interpolation=cv2.INTER_AREA)
    rows = []
    for d_lon, d_lat, d_yaw in ((3.0, 1.0, 4.0), (-2.0, -1.5, -3.0)):
        prior = xy + frames.rot2(yaw) @ np.array([d_lon, d_lat])
        tile, _ = sat.tile(prior, cfg.sat_px, cfg.sat_m_per_px)
        t = xy - prior
        rows.append((ground, tile, yaw + math.radians(d_yaw), [-d_yaw, t[0], t[1]]))
    to = lambda a: torch.as_tensor(np.stack(a), dtype=torch.float32).permute(0, 3, 1, 2) / 255.0  # noqa: E731
    K = scale_intrinsics(torch.as_tensor(cam.K.K, dtype=torch.float32), cfg.ground_hw[1] / cam.K.width)
    return (
        to([r[0] for r in rows]),
        to([r[1] for r in rows]),
        K[None].repeat(len(rows), 1, 1),
        torch.tensor([r[2] for r in rows], dtype=torch.float32),
        torch.tensor([r[3] for r in rows], dtype=torch.float32),
    )


def test_matching_features_peak_at_the_truth_and_random_ones_do_not(flat_pair):
    torch.manual_seed(0)
    b = _batch(flat_pair, CPU)
    good = diagnose(_matched(), [b], seed=3, shifts=True)
    assert good["n"] == 2
    # Raw colour at 1.6 / 0.8 m cells pins the east offset, and at 0.8 m the heading too (3.2 m cells
    # and 1.6 m headings are too coarse for raw colour: learned features exist for that).
    assert good["levels"]["4"]["east_peak_at_truth"] == 1.0, good["levels"]
    assert good["levels"]["2"]["yaw_peak_at_truth"] == good["levels"]["2"]["east_peak_at_truth"] == 1.0
    # What the optimizer compares shows the heading at the truth's translation. (Along this flat world's road
    # the read-out is not pinned, so its share here says nothing; the next test puts it at the truth.)
    view = good["levels"]["2"]["view_yaw_peak_at_truth"]
    assert set(view) == {"truth", "prior", "readout"} and view["truth"] == 1.0
    assert all(0.0 <= v <= 1.0 for v in view.values())
    # The same view at the truth's translation and moved along / across the road: shares for each distance.
    shifted = good["levels"]["2"]["view_heading_at_shift"]
    assert set(shifted) == {"along", "across"} and set(shifted["along"]) == {"0", "2", "8"}
    assert shifted["along"]["0"] == 1.0 and set(shifted["across"]) == {"0.5", "1", "2"}
    assert all(0.0 <= v <= 1.0 for r in shifted.values() for v in r.values())
    # The fixed image features find the heading at the fine level whatever the model (they are not learned).
    assert good["levels"]["2"]["image_view_yaw_peak_at_truth"]["truth"] == 1.0
    # Their landscape at the truth rises towards it from 2 deg off; the slopes' distances are 2 .. 10 deg.
    up = good["levels"]["2"]["image_view_yaw_uphill"]["truth"]
    assert set(up) == {"2", "4", "6", "8", "10"} and up["2"] == 1.0
    # An untrained optimizer outputs zero: its heading is the prior's.
    assert good["optimizer"]["heading_within_1deg"] == good["optimizer"]["prior_heading_within_1deg"]
    # Gauss-Newton on those fixed features, from priors near the truth (both over 1 deg off with this seed),
    # reaches it at the fine level; the shares are shares.
    gn = good["image_gauss_newton"]
    assert set(gn) == {"+-2deg", "+-5deg", "+-10deg"}
    assert gn["+-2deg"]["prior_within_1deg"] == 0.0 and gn["+-2deg"]["level_2_within_1deg"] == 1.0
    assert all(0.0 <= v <= 1.0 for r in gn.values() for v in r.values())
    # With the heading given, the read-outs of matching features and of the image channels find the truth across
    # this flat world's road (along it nothing pins them).
    at = good["readout_at_true_heading"]
    assert set(at) == {"learned", "learned_gp", "image", "image_fine"}
    assert all(at[k]["lateral_within_1m"] == 1.0 for k in at), at
    assert all(0.0 <= at[k]["longitudinal_within_1m"] <= 1.0 and at[k]["longitudinal_median_m"] >= 0.0 for k in at)
    random = diagnose(SeedModel(CPU).eval(), [b])
    assert "view_heading_at_shift" not in random["levels"]["2"]  # only when asked
    assert sum(random["levels"][lv]["east_peak_at_truth"] for lv in ("8", "4", "2")) < 3.0
    assert random["levels"]["2"]["image_view_yaw_peak_at_truth"]["truth"] == 1.0


def test_the_view_at_the_read_out_is_taken_at_the_read_outs_translation(flat_pair, monkeypatch):
    """``view_yaw_peak_at_truth["readout"]`` (and the image features' ``image_view_yaw_peak_at_truth["readout"]``)
    compare at the translation the read-out returns: made to return the truth's, it is the truth's share; made to
    return the prior's, the prior's."""
    b = _batch(flat_pair, CPU)
    model = _matched()
    for name, t in (("truth", b[4][:, 1:]), ("prior", torch.zeros(len(b[4]), 2))):
        monkeypatch.setattr(model, "readout_translation", lambda scores, level=2, t=t: t)
        level = diagnose(model, [b], seed=3)["levels"]["2"]
        for view in (level["view_yaw_peak_at_truth"], level["image_view_yaw_peak_at_truth"]):
            assert view["readout"] == view[name], view


def test_a_bad_checkpoint_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main([str(bad)]) == 2
    assert capsys.readouterr().out.startswith("error: checkpoint")


def test_uphill_is_the_share_of_steps_towards_the_truth_that_raise_the_match():
    """A landscape peaked at offset 0 rises towards it from everywhere (1.0); one that rises with the offset does
    so on one side only (0.5); a step is counted on each side."""
    import numpy as np

    from localizer.diagnose import OFFSETS, uphill

    peaked, sloped = -np.abs(OFFSETS)[None], OFFSETS[None].astype(float)
    assert set(uphill(peaked)) == {"2", "4", "6", "8", "10"}
    assert all(v == 1.0 for v in uphill(peaked).values()) and all(v == 0.5 for v in uphill(sloped).values())
    mixed = np.concatenate([peaked, -peaked])  # one pair peaked, one with its trough at the truth
    assert uphill(mixed)["4"] == 0.5


class Push(torch.nn.Module):
    """Stands in for a pose optimizer that turns the heading by ``deg`` at every update and leaves the translation."""

    def __init__(self, deg: float) -> None:
        super().__init__()
        self.deg = deg

    def forward(self, residual, mask=None):
        out = residual.new_zeros(residual.shape[0], 3)
        out[:, 0] = self.deg
        return out


def test_the_heading_is_followed_update_by_update_and_each_levels_share_is_taken_out(flat_pair):
    """With every level's optimizer turning the heading by 0.75 deg an update, the heading error after update k is
    |0.75 k - d_yaw|; without one level's updates the last estimate is 0.75 x 4 deg off the prior."""
    b = _batch(flat_pair, CPU)  # true heading corrections -4 and +3 deg
    model = _matched()
    model.optimizers = torch.nn.ModuleDict({str(lv): Push(0.75) for lv in (8, 4, 2)})
    opt = diagnose(model, [b], seed=3)["optimizer"]
    k = np.arange(1, 2 * len((8, 4, 2)) + 1)
    want = np.abs(0.75 * k[None] - np.array([-4.0, 3.0])[:, None])
    assert opt["heading_median_deg_after_update"] == pytest.approx(list(np.median(want, axis=0)), abs=1e-4)
    assert opt["heading_within_1deg_after_update"] == list(np.mean(want < 1.0, axis=0))
    assert opt["heading_within_1deg_after_update"][-1] == 0.0  # 4.5 deg: past the +3 deg pair
    # Four updates of 0.75 deg land on the +3 deg pair exactly, whichever level stands still.
    assert opt["heading_within_1deg_without_level"] == {"8": 0.5, "4": 0.5, "2": 0.5}
    assert opt["heading_within_1deg"] == 0.0 and opt["prior_heading_within_1deg"] == 0.0
    # The hook is gone afterwards: the model's own poses are the six pushes again.
    assert not any(m._forward_hooks for m in model.optimizers.values())
    # Started at the true translation the pushes are the same (they do not read it); the start is that translation.
    assert opt["heading_within_1deg_from_true_translation"] == opt["heading_within_1deg"]
    ground, sat, K, yaw0, target = b
    poses = poses_from(_matched(), target[:, 1:], ground, sat, K, yaw0, *camera_matrices(frames.CameraMount()))
    assert len(poses) == 6 and all(torch.equal(p[:, 1:], target[:, 1:]) and not p[:, 0].any() for p in poses)


def test_a_stored_splits_pairs_are_diagnosed_and_a_missing_split_is_a_one_line_error(tmp_path, capsys):
    """``--split FILE --n 2``: two of a stored split's queries, rendered as training's validation renders them."""
    import json

    from localizer.query_splits import make_split, save_split
    from localizer.registry import CHECKPOINT_DIR
    from tests.worlds import SMALL

    ckpt = str(CHECKPOINT_DIR / "seed-cpu.pt")
    assert main([ckpt, "--split", "no-such-split"]) == 2
    assert capsys.readouterr().out.startswith("error: split file not found")
    split = save_split(tmp_path / "s.json", "val", make_split("val", 2, seed=9, worlds=[SMALL]), "test", 9, 20.0, 10.0)
    out = tmp_path / "d.json"
    assert main([ckpt, "--split", str(split), "--n", "2", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["n"] == 2 and len(res["optimizer"]["heading_within_1deg_after_update"]) == 6
    # A config in place of the checkpoint: random weights of its model at the sizes --set gives, the same pairs
    # rendered at those sizes; a --set that is no field, or one beside a checkpoint, is a one-line error.
    sizes = ["ground_hw=32,128", "sat_px=128", "sat_m_per_px=0.8", "width=4", "search_m=16"]
    small = ["cpu", *(a for kv in sizes for a in ("--set", kv)), "--split", str(split), "--n", "2"]
    assert main([*small, "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["n"] == 2 and set(res["readout_at_true_heading"]) == {"learned", "learned_gp", "image", "image_fine"}
    capsys.readouterr()
    assert main(["cpu", "--set", "no_such_field=1", "--split", str(split)]) == 2
    assert capsys.readouterr().out.startswith("error: --set")
    assert main([ckpt, "--set", "width=4"]) == 2
    assert capsys.readouterr().out.startswith("error: --set")
