"""The backbones (localizer.backbone): normalised levels with uncertainty, the fixed image channels."""

import pytest
import torch

from localizer.backbone import VGGUNet


def test_backbone_levels_are_l2_normalised_with_uncertainty():
    net = VGGUNet(width=8, with_uncertainty=True)
    with torch.no_grad():
        feats, unc = net(torch.rand(2, 3, 64, 128))
    assert [tuple(f.shape) for f in feats] == [(2, 32, 8, 16), (2, 16, 16, 32), (2, 8, 32, 64)]
    for f in feats:
        assert torch.allclose(f.norm(dim=1), torch.ones_like(f[:, 0]), atol=1e-5)
    assert unc.shape == (2, 1, 32, 64) and float(unc.min()) > 0 and float(unc.max()) < 1


def test_fixed_image_channels_ignore_exposure_and_weigh_beta_in_the_cosine():
    from localizer.backbone import image_channels

    torch.manual_seed(0)
    img = torch.rand(2, 3, 32, 64) * 0.5 + 0.2
    a, b = image_channels(img), image_channels(0.8 * img + 0.1)  # darker, lifted: the same local contrast
    assert a.shape == (2, 3, 32, 64) and torch.allclose(a, b, atol=0.05)
    net = VGGUNet(8, image_weight=0.25)
    feats = net(img)
    assert [f.shape[1] for f in feats] == [32, 16, 8]  # the width's channels, 3 of them fixed
    for f in feats:
        assert torch.allclose(f.norm(dim=1), torch.ones(1), atol=1e-5)
        # The image part holds beta of the squared length: cosines add as (1 - beta) learned + beta image.
        assert torch.allclose(f[:, -3:].pow(2).sum(1), torch.full_like(f[:, 0], 0.25), atol=1e-5)
    with pytest.raises(ValueError, match="image_weight"):
        VGGUNet(8, image_weight=1.0)
