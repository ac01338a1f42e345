"""Training objective: units, triplet behaviour, Kendall weighting."""

import math

import torch

from localizer.losses import KendallWeights, pose_l1, triplet, truth_uv


def test_pose_l1_normalised_units():
    target = torch.zeros(1, 3)
    assert math.isclose(
        float(pose_l1([torch.tensor([[10.0, 0.0, 0.0]])], target)), 1.0 / 3.0, rel_tol=1e-6
    )  # 10 deg = 1 unit
    assert math.isclose(
        float(pose_l1([torch.tensor([[0.0, 20.0, 20.0]])], target)), 2.0 / 3.0, rel_tol=1e-6
    )  # 20 m: 1 unit
    both = pose_l1([torch.tensor([[10.0, 0.0, 0.0]]), torch.zeros(1, 3)], target)
    assert math.isclose(float(both), 1.0 / 6.0, rel_tol=1e-6)  # averaged over outputs


def test_triplet_is_small_when_the_truth_wins():
    s = torch.zeros(1, 5, 5)
    s[0, 2, 3] = 1.0
    good = triplet(s, torch.tensor([[3, 2]]))
    bad = triplet(s, torch.tensor([[0, 0]]))
    assert float(good) < 1e-3 < float(bad)
    assert math.isclose(float(bad), (math.log(2) * 23 + math.log1p(math.exp(10))) / 24, rel_tol=1e-5)


def test_kendall_initial_weights():
    k = KendallWeights()
    total = k(torch.tensor(1.0), torch.tensor(1.0))
    assert math.isclose(total.item(), math.exp(5) - 5 + math.exp(3) - 3, rel_tol=1e-6)
    total.backward()
    assert k.log_var.grad is not None


def test_truth_uv_indexes_the_offset_in_the_window():
    # 0.8 m cells, radius 5: the window's centre is (5, 5); east is +u, north is -v.
    uv = truth_uv(torch.tensor([[1.6, -0.8], [0.0, 0.0], [100.0, 100.0]]), 0.8, 5)
    assert uv.tolist() == [[7, 6], [5, 5], [10, 0]]  # the last one clipped to the window
