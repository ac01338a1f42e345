"""Uncertainty-guided correlation: known offsets are recovered, to sub-pixel; U re-weights."""

import torch

from localizer.correlation import masked_ncc, probability, subpixel_argmax, uncertainty_guided


def _features(seed, B=2, C=8, H=64, W=64):
    g = torch.Generator().manual_seed(seed)
    f = torch.nn.functional.avg_pool2d(torch.randn(B, C, H + 2, W + 2, generator=g), 3, 1)  # smooth a little
    return f / f.norm(dim=1, keepdim=True)


def test_integer_offsets_are_recovered_exactly():
    sat = _features(0)
    h = w = 24
    radius = 10
    shifts = [(3, -4), (-7, 6)]
    cy, cx = (64 - h) // 2, (64 - w) // 2
    tmpl = torch.stack([sat[b, :, cy + dv:cy + dv + h, cx + du:cx + du + w] for b, (du, dv) in enumerate(shifts)])
    mask = torch.ones(2, 1, h, w)
    mask[:, :, :5] = 0  # a partly invalid template still matches
    s = masked_ncc(sat, tmpl, mask, radius)
    assert s.shape == (2, 21, 21)
    best = subpixel_argmax(s)
    for b, (du, dv) in enumerate(shifts):
        assert abs(float(best[b, 0]) - du) < 0.35 and abs(float(best[b, 1]) - dv) < 0.35
        assert float(s[b, radius + dv, radius + du]) > 0.999


def test_subpixel_offset():
    # A smooth blob shifted by half a pixel: the quadratic refinement lands between the pixels.
    yy, xx = torch.meshgrid(torch.arange(48.0), torch.arange(48.0), indexing="ij")
    blob = lambda cx, cy: torch.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 18.0)  # noqa: E731
    sat = torch.stack([blob(23.5 + 2.5, 23.5 - 1.5), torch.ones(48, 48) * 0.1])[None]
    tmpl = torch.stack([blob(11.5, 11.5)[:24, :24], torch.ones(24, 24) * 0.1])[None]  # centred at 23.5 when placed
    s = masked_ncc(sat, tmpl, torch.ones(1, 1, 24, 24), 6)
    du, dv = subpixel_argmax(s)[0].tolist()
    assert abs(du - 2.5) < 0.2 and abs(dv + 1.5) < 0.2


def test_uncertainty_reweights_and_probability_normalises():
    s = torch.zeros(1, 5, 5)
    s[0, 2, 2] = 0.5
    s[0, 0, 4] = 0.4
    U = torch.ones(1, 1, 9, 9)
    U[0, 0, 2, 6] = 0.5  # candidate (du, dv) = (2, -2) is certain: its score doubles
    g = uncertainty_guided(s, U, 2)
    assert torch.argmax(g.flatten()).item() == 4  # row 0, column 4
    p = probability(g)
    assert torch.allclose(p.sum(dim=(1, 2)), torch.ones(1))
