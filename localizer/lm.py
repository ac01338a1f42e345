"""``lm``: a deep-LM style baseline — Levenberg–Marquardt over (yaw, tx, ty) on projected features.

The paper's main competitor (Shi & Li, CVPR 2022) projects learned ground features onto the overhead
plane at the current pose and minimises their difference to the satellite features with
Levenberg–Marquardt, coarse to fine. Here the features are a seed model's backbones (by default those of
``localizer/checkpoints/seed-cpu-rot.pt``, :data:`localizer.registry.LM_CHECKPOINT`, the figures' in
docs/findings.md), projected by the same geometry (no cross-view transformer, no dense search): residual
r(p) = (F_gp(p) - F_s) * mask at each level 1/8, 1/4, 1/2; Jacobian by central differences in the three
parameters (forward differences point the wrong way on these rough costs);
damping ``lambda`` raised on a rejected step and lowered on an accepted one. The pose stays within the query's
prior box (search range and rotation range).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

import frames
from localizer.base import Fix, Query
from localizer.inputs import to_world_frame
from localizer.model import LEVELS, SeedModel
from localizer.projection import camera_matrices, project_to_overhead, scale_intrinsics
from localizer.seed import SeedLocalizer


class LMLocalizer(SeedLocalizer):
    def __init__(self, model: SeedModel, iterations: tuple[int, ...] = (5, 5, 3), lam0: float = 1e-2) -> None:
        super().__init__(model, "lm")
        self.iterations, self.lam0 = iterations, lam0

    def _residual(self, fg, fs, K, R_cv, t_vc, grid, p: torch.Tensor) -> torch.Tensor:
        """p = (yaw [rad], tx, ty [m]) -> flat residual over the level's overhead cells, scaled so that
        its squared norm is the mean over the cells the camera sees."""
        f, m = project_to_overhead(fg, K, R_cv, t_vc, p[None, 0], p[None, 1:], grid)
        f = F.normalize(f, dim=1) * m
        # Per seen cell (a sum would favour poses that see fewer cells of the tile).
        return ((f - fs) * m).flatten() / m.sum().clamp(min=1.0).sqrt()

    @torch.no_grad()
    def localize(self, q: Query) -> Fix:
        ground, sat, K, turn, yaw0 = self._inputs(q)
        R_cv, t_vc = camera_matrices(q.mount)
        model = self.model
        fg = model.ground_net(ground)
        fs, _u = model.sat_net(sat)
        half_t = 0.5 * q.search_range_m
        half_r = math.radians(0.5 * q.rotation_range_deg)
        p = torch.tensor([yaw0, 0.0, 0.0])
        for i, lv in enumerate(LEVELS):
            Kl = scale_intrinsics(K, 1.0 / lv)
            grid = model._grid(lv, fg[i].device, sat.shape[-1])
            res = lambda pp: self._residual(fg[i], fs[i], Kl, R_cv, t_vc, grid, pp)  # noqa: E731
            steps = torch.tensor([math.radians(0.25), 0.1 * lv, 0.1 * lv])
            lam = self.lam0
            r = res(p)
            cost = float(r @ r)
            for _ in range(self.iterations[i]):
                J = torch.stack([(res(p + e) - res(p - e)) / (2 * e.sum()) for e in torch.diag(steps)], dim=1)
                H = J.T @ J
                g = J.T @ r
                delta = -torch.linalg.solve(H + lam * torch.diag(torch.diagonal(H).clamp(min=1e-9)), g)
                cand = p + delta
                cand[0] = yaw0 + float(np.clip(frames.wrap_pi(float(cand[0]) - yaw0), -half_r, half_r))
                cand[1:] = cand[1:].clamp(-half_t, half_t)
                r_new = res(cand)
                c_new = float(r_new @ r_new)
                if c_new < cost:
                    p, r, cost, lam = cand, r_new, c_new, max(lam / 10.0, 1e-6)
                else:
                    lam = min(lam * 10.0, 1e6)

        yaw, t = to_world_frame(turn, float(p[0]), p[1:].numpy().astype(float))
        xy = np.asarray(q.tile_geo.center_xy, float) + t
        # Confidence: how much of the residual the fit explained at the finest level (0 = none).
        r0 = self._residual(
            fg[-1],
            fs[-1],
            scale_intrinsics(K, 1.0 / LEVELS[-1]),
            R_cv,
            t_vc,
            model._grid(LEVELS[-1], fg[-1].device, sat.shape[-1]),
            torch.tensor([yaw0, 0.0, 0.0]),
        )
        conf = float(np.clip(1.0 - cost / max(float(r0 @ r0), 1e-9), 0.0, 1.0))
        return Fix(xy, yaw, conf, None)


def make_lm(checkpoint: str | None = None) -> LMLocalizer:
    from localizer.checkpoint import model_from_checkpoint
    from localizer.registry import lm_checkpoint

    return LMLocalizer(model_from_checkpoint(checkpoint or lm_checkpoint()))
