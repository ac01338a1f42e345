"""Uncertainty-guided spatial correlation: the seed method's translation read-out (torch).

The ground features synthesised overhead at the estimated heading and zero translation are a
template (with its visibility mask); it slides over the satellite features of the search window as
a normalised cross-correlation, numerator and masked normaliser each one FFT correlation. Each score is divided
by the satellite branch's uncertainty
U in (0, 1) at that location, the argmax is refined to sub-pixel by a quadratic fit, and the offset
of the argmax from the window centre is the translation. Only the requested level is correlated.
"""

from __future__ import annotations

import torch


def masked_ncc(sat: torch.Tensor, template: torch.Tensor, mask: torch.Tensor, radius: int) -> torch.Tensor:
    """Normalised cross-correlation of a masked template over offsets within +-radius px.

    Args:
        sat: [B, C, H, W] satellite features, the template's zero-offset placement centred in it.
        template: [B, C, h, w]; ``mask`` [B, 1, h, w] (1 where the template is valid).
    Leading dimensions broadcast: ``sat`` [B, 1, C, H, W] against templates [B, P, C, h, w] correlates
    P templates with one satellite map, transforming the map once.
    Returns:
        [B, 2 radius + 1, 2 radius + 1] scores (or [B, P, ...]); entry [b, radius + dv, radius + du] is the
        score of the template moved by (du, dv) pixels (u right, v down).
    """
    H, W = sat.shape[-2:]
    h, w = template.shape[-2:]
    cy, cx = (H - h) // 2, (W - w) // 2
    y0, x0 = cy - radius, cx - radius
    if y0 < 0 or x0 < 0 or y0 + h + 2 * radius > H or x0 + w + 2 * radius > W:
        raise ValueError("the search window does not fit in the satellite feature map")
    win = sat[..., y0 : y0 + h + 2 * radius, x0 : x0 + w + 2 * radius]
    t = template * mask
    n = 2 * radius + 1
    num = _xcorr(win, t, n)  # [B, n, n]
    den = _xcorr((win * win).sum(dim=-3, keepdim=True), mask, n)
    t_norm = t.flatten(-3).norm(dim=-1).clamp(min=1e-6)
    return num / (den.clamp(min=1e-6).sqrt() * t_norm[..., None, None])


def _xcorr(win: torch.Tensor, t: torch.Tensor, n: int) -> torch.Tensor:
    """Valid cross-correlation summed over channels, by FFT:
    out[b, dy, dx] = sum win[b, :, y + dy, x + dx] t[b, :, y, x].

    The window is exactly template + n - 1 in each dimension, so the circular correlation has no wrap
    in the n x n valid part. Leading dimensions (before the channels) broadcast.
    """
    Hw, Ww = win.shape[-2:]
    Wf = torch.fft.rfft2(win, s=(Hw, Ww))
    Tf = torch.fft.rfft2(t, s=(Hw, Ww))
    out = torch.fft.irfft2((Wf * Tf.conj()).sum(dim=-3), s=(Hw, Ww))
    return out[..., :n, :n]


def subpixel_argmax(scores: torch.Tensor) -> torch.Tensor:
    """[B, N, N] -> [B, 2] (du, dv) of the maximum relative to the centre, quadratic-refined."""
    B, N, _ = scores.shape
    flat = scores.flatten(1).argmax(dim=1)
    iv, iu = flat // N, flat % N
    out = torch.zeros(B, 2, dtype=scores.dtype, device=scores.device)
    for b in range(B):
        v, u = int(iv[b]), int(iu[b])
        du = dv = 0.0
        if 0 < u < N - 1:
            a, c0, c = scores[b, v, u - 1], scores[b, v, u], scores[b, v, u + 1]
            den = a - 2 * c0 + c
            du = float((0.5 * (a - c) / den).clamp(-0.5, 0.5)) if abs(float(den)) > 1e-12 else 0.0
        if 0 < v < N - 1:
            a, c0, c = scores[b, v - 1, u], scores[b, v, u], scores[b, v + 1, u]
            den = a - 2 * c0 + c
            dv = float((0.5 * (a - c) / den).clamp(-0.5, 0.5)) if abs(float(den)) > 1e-12 else 0.0
        out[b, 0] = u - (N - 1) / 2 + du
        out[b, 1] = v - (N - 1) / 2 + dv
    return out


def uncertainty_guided(scores: torch.Tensor, uncertainty: torch.Tensor, radius: int) -> torch.Tensor:
    """Divide the scores by the satellite uncertainty U at each candidate location.

    ``uncertainty`` is [B, 1, H, W] on the satellite feature grid; the candidate of offset (du, dv)
    sits at the map centre plus (du, dv).
    """
    B, _, H, W = uncertainty.shape
    cy, cx = (H - 1) // 2, (W - 1) // 2
    U = uncertainty[:, 0, cy - radius : cy + radius + 1, cx - radius : cx + radius + 1]
    return scores / U.clamp(min=1e-3)


def probability(scores: torch.Tensor, temperature: float = 0.1) -> torch.Tensor:
    """Softmax of scores over the search window: [B, N, N] summing to one."""
    return torch.softmax(scores.flatten(1) / temperature, dim=1).reshape_as(scores)
