"""The seed method's training objective (torch).

* Pose: L1 on every output of the neural pose optimizer (levels x iterations), in normalised units
  (shifts / 20 m, heading / 10 deg).
* Correlation: a triplet loss on the correlation map — softplus(gamma (s_neg - s_pos)) averaged
  over every negative location, gamma = 10, s_pos the score at the true location (``truth_uv``).
  Training may apply it at the coarser levels too (the mean over levels; see ``TrainConfig``).
* The two combined with learned Kendall weights: exp(-l1) L_pose + l1 + exp(-l2) L_corr + l2,
  l1 initialised to -5, l2 to -3.

Not in the paper, off by default: rotation negatives (``TrainConfig.rotation_negatives``, computed in
``localizer.train.optimise``) add softplus(gamma (cos_wrong - cos_true)) over wrong headings at the true
translation to the correlation loss.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

SHIFT_UNIT_M = 20.0
HEADING_UNIT_DEG = 10.0


def pose_l1(predictions: list[torch.Tensor], target: torch.Tensor) -> torch.Tensor:
    """Mean L1 over optimizer outputs; each prediction and ``target`` are [B, 3] = (dyaw [deg],
    dx [m], dy [m]) of the remaining pose error."""
    scale = torch.tensor([HEADING_UNIT_DEG, SHIFT_UNIT_M, SHIFT_UNIT_M], dtype=target.dtype, device=target.device)
    return torch.stack([((p - target).abs() / scale).mean() for p in predictions]).mean()


def truth_uv(t: torch.Tensor, m_per_cell: float, radius: int) -> torch.Tensor:
    """Index (u, v) [B, 2] of the true offset ``t`` [B, 2] (east, north [m] from the tile centre) in a
    correlation window of half size ``radius`` cells of ``m_per_cell`` (u right = east, v down = south),
    clipped to the window."""
    uv = torch.stack([t[:, 0] / m_per_cell + radius, -t[:, 1] / m_per_cell + radius], dim=1)
    return torch.round(uv).clamp(0, 2 * radius).long()


def triplet(scores: torch.Tensor, pos_uv: torch.Tensor, gamma: float = 10.0) -> torch.Tensor:
    """scores [B, N, N] over the search window; ``pos_uv`` [B, 2] integer (u, v) index of the truth."""
    B, N, _ = scores.shape
    flat = scores.flatten(1)
    idx = pos_uv[:, 1].long() * N + pos_uv[:, 0].long()
    s_pos = flat.gather(1, idx[:, None])
    neg = torch.ones_like(flat, dtype=torch.bool)
    neg[torch.arange(B, device=idx.device), idx] = False
    loss = F.softplus(gamma * (flat - s_pos))
    return (loss * neg).sum(dim=1).div(neg.sum(dim=1)).mean()


class KendallWeights(nn.Module):
    def __init__(self, init_pose: float = -5.0, init_corr: float = -3.0) -> None:
        super().__init__()
        self.log_var = nn.Parameter(torch.tensor([init_pose, init_corr]))

    def forward(self, pose_loss: torch.Tensor, corr_loss: torch.Tensor) -> torch.Tensor:
        l1, l2 = self.log_var[0], self.log_var[1]
        return torch.exp(-l1) * pose_loss + l1 + torch.exp(-l2) * corr_loss + l2
