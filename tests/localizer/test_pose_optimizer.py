"""The neural pose optimizer (localizer.pose_optimizer): any input size, a zero start, shifted windows."""

import torch


def test_pose_optimizer_any_size_starts_at_zero_and_learns():
    from localizer.pose_optimizer import NeuralPoseOptimizer

    torch.manual_seed(0)
    opt = NeuralPoseOptimizer(in_dim=8, dim=16, depth=2, heads=2, window=4)
    for H, W in ((16, 16), (13, 21)):
        with torch.no_grad():
            out = opt(torch.randn(2, 8, H, W), torch.ones(2, 1, H, W))
        assert out.shape == (2, 3) and float(out.abs().max()) == 0.0  # zero-initialised head
    # One batch, a few Adam steps: the update regresses a target that depends on the input.
    x = torch.randn(4, 8, 16, 16)
    target = torch.stack([x[:, 0].mean(dim=(1, 2)) * 5, x[:, 1].mean(dim=(1, 2)) * 5, torch.zeros(4)], dim=1)
    optim = torch.optim.Adam(opt.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        loss = (opt(x) - target).abs().mean()
        first = first if first is not None else float(loss.detach())
        optim.zero_grad()
        loss.backward()
        optim.step()
    assert float(loss.detach()) < 0.5 * first


def test_shifted_window_mask_blocks_wrapped_neighbours():
    from localizer.pose_optimizer import _shift_mask

    m = _shift_mask(8, 8, 4, 2, "cpu")
    assert m.shape == (4, 16, 16)
    assert torch.isinf(m[-1]).any() and not torch.isinf(m[0]).any()  # the corner window mixes regions
