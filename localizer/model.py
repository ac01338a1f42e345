"""The seed model assembled: backbones, GP + cross-view transformer, pose optimizer, correlation.

Poses are relative to the prior: the satellite tile is centred on the prior position, and the model
estimates the vehicle's yaw and its position ``t`` [m] from the tile centre in the tile's frame (along its +u
and -v axes: east and north for a north-up tile; see ``SeedConfig.tile_frame``). Coarse to fine over the levels
1/8, 1/4, 1/2 for ``iterations`` rounds, the optimizer updates (yaw, t); only its final yaw is kept (its
translations are supervised and discarded). The translation is read out by the uncertainty-guided correlation of
the finest level's synthesised features at (final yaw, t = 0) against the satellite features. Training may also
correlate the coarser levels (``aux_levels``) to give their features a matching signal of their own.

Beyond the paper (off by default): serving may re-pick the final yaw by a rotation search over the
correlation peak (``SeedConfig.yaw_search_deg``, :meth:`SeedModel.search_yaw`), and training may compare
the features at the true pose with those at wrong headings (``aligned_cosine``; see
``TrainConfig.rotation_negatives``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from errors import CvloopError
from localizer.attention import GeometryGuidedCrossAttention
from localizer.backbone import IMAGE_CHANNELS, VGGUNet, beside_image_channels
from localizer.correlation import masked_ncc, probability, subpixel_argmax, uncertainty_guided
from localizer.pose_optimizer import NeuralPoseOptimizer
from localizer.projection import overhead_grid, project_cells, sample_cells, scale_intrinsics

LEVELS = (8, 4, 2)  # feature strides, coarse to fine
GRADIENT_STEP_DEG = 1.0  # central-difference step of ``optimizer_gradient`` [deg]
GRADIENT_SCALE = 10.0  # scales g and h to about unit size for unit-length features at a few degrees off
PROFILE_STEP_DEG = 2.0  # spacing of the headings of ``optimizer_heading_profile`` [deg]


@dataclass(frozen=True)
class SeedConfig:
    """Model configuration. ``paper``: the paper's sizes (a GPU); ``cpu``: what trains on 2 cores."""

    name: str = "cpu"
    ground_hw: tuple[int, int] = (64, 256)  # ground image fed to the model [px]
    sat_px: int = 256  # satellite tile fed to the model [px]
    sat_m_per_px: float = 0.4
    width: int = 16  # backbone width w: 4w / 2w / w channels at 1/8, 1/4, 1/2
    heads: int = 4
    radius: int = 1  # columns each side of the projected one, for cross-attention
    optimizer_dim: int = 32
    window: int = 8
    iterations: int = 2
    search_m: float = 20.0  # the correlation searches +- search_m (east and north)
    use_transformer: bool = True  # False: seed-gp (geometry projection only)
    use_uncertainty: bool = True  # False: seed-nounc
    # What the pose optimizer sees at each update: "g2s", the cross-view transformer's F_g2s (and its
    # decoder's finer levels) synthesised at the current pose; "gp", the plain geometry-projected ground
    # features of that level (the public code's default optimizer, TransV1G2SP), the transformer then
    # only in the translation read-out.
    optimizer_input: str = "g2s"
    # With ``optimizer_input = "gp"``: the levels whose pose optimizer compares F_g2s all the same (the transformer and
    # the decoder's lift synthesised at its current pose). At 1/2 the plain projection of the learned features
    # matches nothing in the satellite's (only the lift is trained to; docs/findings.md, "Along the road with the
    # heading given"), so a "gp" optimizer there reads a view without the pose in it.
    optimizer_g2s_levels: tuple[int, ...] = ()
    # With ``optimizer_g2s_levels``: their F_g2s synthesised once, at the prior's heading and the tile centre (what the
    # read-out start synthesises anyway), and moved rigidly to each update's pose (``move_overhead``), in place of a
    # synthesis (transformer and lift) per update. Synthesis commutes with a rigid move up to resampling, the
    # decoder's convolutions and the cells the camera sees at one pose and not the other (masked).
    optimizer_g2s_warp: bool = False
    # Each optimizer update bounded by tanh to +-(10 deg, 20 m) (True), or the head's linear output in
    # those units (False, as the public code's Swin head).
    update_cap: bool = True
    # Two more input channels for the optimizer: each seen cell's position in the frame of the current
    # estimate (forward, left; over the grid's half width). Its convolutions, attention windows without a
    # position bias and the mean over cells are otherwise blind to where a residual lies, and a heading error
    # is a displacement that turns with the side of the vehicle (forward on one, backward on the other),
    # which averages to nothing without it.
    optimizer_coords: bool = False
    # The synthesised features themselves beside the residual: F_g2s - F_s alone cannot say which way a
    # misalignment goes (f(x + d) - f(x) ~ f'(x) d needs f' to give the sign of d); with f beside it the
    # optimizer can form the Gauss-Newton product of the residual and the features' gradient.
    optimizer_features: bool = False
    # Two more input channels for the optimizer: per seen cell, the Gauss-Newton terms of the heading,
    # g = sum_c r_c df_c/dyaw and h = sum_c (df_c/dyaw)^2 (the derivative by central difference over
    # +-``GRADIENT_STEP_DEG``; per degree), so that the mean over cells is the gradient and curvature of the
    # residual's energy along the heading. A network whose layers are linear in r and f until their
    # nonlinearities cannot form that product itself.
    optimizer_gradient: bool = False
    # 2n + 1 more input channels for the optimizer: per seen cell, the match (cosine) of what it compares
    # at the headings yaw + k x ``PROFILE_STEP_DEG``, k = -n..n, with the satellite features. The heading
    # shows in these features as a global peak of that match, beyond the reach of a local slope from
    # +-10 deg priors (docs/findings.md, "Where the heading is lost in seed-prior"); the profile hands the
    # optimizer the peak itself to read. 0 = off.
    optimizer_heading_profile: int = 0
    # Where the pose optimizer starts: "prior", at the prior's translation (t = 0), as the paper and the public
    # code; "readout", at the translation the correlation read-out finds at the prior's heading. With the truth up
    # to 20 m away the features compared at t = 0 show no heading (their landscape peaks at the true heading less
    # often than chance); at the read-out's translation they show it as often as at the true translation
    # (docs/findings.md, "The pose optimizer started at the read-out"). The start is not
    # differentiated; the read-out at the optimizer's heading follows as before.
    optimizer_start: str = "prior"
    # With ``optimizer_start = "readout"``: each round after the first starts, too, at the read-out's translation, now
    # at the heading the previous round reached, in place of the translation the previous round's updates left (the
    # read-out is the better estimate across the road, and the heading the optimizer's view shows is lost within 1 m
    # across). Not differentiated. Served on weights trained without it, it costs heading (docs/findings.md, "Where
    # the heading is lost: across the road, not along it").
    round_readout: bool = False
    # Weight beta of three fixed image channels beside the learned features at every level, in both
    # branches (``localizer.backbone.VGGUNet``); 0 = the paper's features only.
    image_weight: float = 0.0
    # Weight beta of the three fixed image channels beside the pose optimizer's view and the satellite features
    # it compares them with (``localizer.backbone.beside_image_channels``), and nowhere else: the read-out and the
    # optimizer's start keep the learned features alone. 0 = off. Needs ``optimizer_input = "gp"`` (the
    # transformer takes the learned channels only) and ``image_weight = 0``.
    optimizer_image: float = 0.0
    # The levels ``optimizer_image`` applies at (the others' optimizers compare the learned features alone).
    optimizer_image_levels: tuple[int, ...] = (8, 4, 2)
    # The frame of the model's tile (``localizer.inputs.tile_turn``): "world", north-up, the model taking and giving
    # world yaws; "prior", turned so that the prior's heading points up the tile, as the public code's loader
    # rotates the satellite image to the vehicle's heading, so that every query reaches the model in the same
    # orientation and only the residual rotation is left to find.
    tile_frame: str = "world"
    # Serving: a rotation search after the pose optimizer (``SeedModel.search_yaw``) over its yaw
    # +- yaw_search_deg in yaw_search_step_deg steps, on the correlation peak at yaw_search_level;
    # 0 = off (the paper's heading: the optimizer's last rotation).
    yaw_search_deg: float = 0.0
    yaw_search_step_deg: float = 1.0
    yaw_search_level: int = 4
    # The levels whose pose optimizers make their updates, coarse to fine in each round (the others' are skipped,
    # their cost with them; their weights stay in the model, so an export may change it with ``--set``). All of
    # ``LEVELS``: every update.
    optimizer_levels: tuple[int, ...] = (8, 4, 2)
    # Serving: the final heading kept within the query's stated heading range (the prior's +- half of it) before
    # the translation read-out (``SeedModel.forward``'s ``yaw_range_deg``). Off: the optimizer's heading, wherever
    # its updates went. Which checkpoints it suits, with figures: docs/findings.md ("The heading kept within the
    # stated range").
    heading_within_prior: bool = False
    # Serving, with ``heading_within_prior``: a query whose stated heading range is within +- this [deg] keeps its
    # prior's heading (the optimizer's heading is dropped, the translation read out at the prior's), for a model
    # whose heading is coarser than such a prior, as the filter's +-1 deg. 0: off. Its closed-control figures:
    # docs/findings.md ("The long recipe in one 6000-step run").
    heading_kept_within_deg: float = 0.0
    # Serving (``localizer.seed.SeedLocalizer``): how many times a query is localized, each pass after the first
    # with the heading the pass before reached (kept within the stated range) as the prior's. With ``tile_frame =
    # "prior"`` the tile is turned to it: the model sees its tile nearer the orientation it is best at (the truth up
    # the tile) and reads its start across the road at a heading nearer the truth (in the world frame only the
    # start moves). The fix is the last pass's. 1: the paper's single pass. Figures: docs/findings.md ("The tile
    # turned to the heading found").
    serve_passes: int = 1

    def __post_init__(self) -> None:
        h, w = self.ground_hw
        if min(h, w, self.sat_px) < 32 or h % 8 or w % 8 or self.sat_px % 8:
            raise CvloopError(f"ground_hw {list(self.ground_hw)} / sat_px {self.sat_px}: multiples of 8, >= 32 px")
        for name in ("width", "heads", "radius", "optimizer_dim", "window", "iterations"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < (0 if name == "radius" else 1):
                raise CvloopError(f"{name} {v!r}: an integer >= {0 if name == 'radius' else 1}")
        if (4 * self.width) % self.heads or self.optimizer_dim % max(1, self.heads // 2):
            raise CvloopError(f"heads {self.heads}: must divide 4 x width ({4 * self.width}) and half of them "
                              f"optimizer_dim ({self.optimizer_dim})")
        if not (self.sat_m_per_px > 0.0 and self.search_m > 0.0):
            raise CvloopError(f"sat_m_per_px {self.sat_m_per_px} / search_m {self.search_m}: both > 0")
        if not isinstance(self.optimizer_heading_profile, int) or self.optimizer_heading_profile < 0:
            raise CvloopError(f"optimizer_heading_profile {self.optimizer_heading_profile!r}: an integer >= 0")
        if not 0.0 <= self.image_weight < 1.0:
            raise CvloopError(f"image_weight {self.image_weight}: 0 <= beta < 1")
        if not 0.0 <= self.optimizer_image < 1.0:
            raise CvloopError(f"optimizer_image {self.optimizer_image}: 0 <= beta < 1")
        if not self.optimizer_image_levels or not set(self.optimizer_image_levels) <= set(LEVELS):
            raise CvloopError(f"optimizer_image_levels {list(self.optimizer_image_levels)}: some of {list(LEVELS)}")
        if self.optimizer_image > 0 and (self.optimizer_input != "gp" or self.image_weight > 0):
            raise CvloopError(f"optimizer_image {self.optimizer_image}: needs optimizer_input 'gp' and "
                              f"image_weight 0 (here {self.optimizer_input!r}, {self.image_weight})")
        g2s = set(self.optimizer_g2s_levels)
        if g2s and (self.optimizer_input != "gp" or not g2s <= set(LEVELS)
                    or (self.optimizer_image > 0 and g2s & set(self.optimizer_image_levels))):
            raise CvloopError(f"optimizer_g2s_levels {list(self.optimizer_g2s_levels)}: some of {list(LEVELS)}, with "
                              "optimizer_input 'gp', and none of optimizer_image_levels when optimizer_image is on")
        if self.optimizer_g2s_warp and not g2s:
            raise CvloopError("optimizer_g2s_warp: moves the F_g2s of optimizer_g2s_levels, which names none")
        if not self.optimizer_levels or not set(self.optimizer_levels) <= set(LEVELS):
            raise CvloopError(f"optimizer_levels {list(self.optimizer_levels)}: some of {list(LEVELS)}")
        if self.tile_frame not in ("world", "prior"):
            raise CvloopError(f"tile_frame {self.tile_frame!r}: 'world' or 'prior'")
        if self.optimizer_start not in ("prior", "readout"):
            raise CvloopError(f"optimizer_start {self.optimizer_start!r}: 'prior' or 'readout'")
        if self.round_readout and self.optimizer_start != "readout":
            raise CvloopError("round_readout: each round restarts at the read-out, which needs optimizer_start = "
                              "'readout'")
        if self.optimizer_input not in ("g2s", "gp"):
            raise CvloopError(f"optimizer_input {self.optimizer_input!r}: 'g2s' or 'gp'")
        if self.yaw_search_level not in LEVELS or self.yaw_search_deg < 0 or self.yaw_search_step_deg <= 0:
            raise CvloopError(f"yaw search {self.yaw_search_deg} deg in {self.yaw_search_step_deg} deg steps at level "
                              f"{self.yaw_search_level}: a half range >= 0, a step > 0, a level of {list(LEVELS)}")
        if not isinstance(self.serve_passes, int) or self.serve_passes < 1:
            raise CvloopError(f"serve_passes {self.serve_passes!r}: an integer >= 1")
        if self.heading_kept_within_deg < 0 or (self.heading_kept_within_deg > 0 and not self.heading_within_prior):
            raise CvloopError(f"heading_kept_within_deg {self.heading_kept_within_deg}: >= 0, and above 0 only with "
                              "heading_within_prior")

    def to_dict(self) -> dict:
        return asdict(self)

    def yaw_search(self) -> tuple | None:
        """The ``yaw_search`` argument of ``SeedModel.forward`` this configuration serves with (None: off)."""
        if self.yaw_search_deg <= 0:
            return None
        n = int(round(self.yaw_search_deg / self.yaw_search_step_deg))
        return tuple(k * self.yaw_search_step_deg for k in range(-n, n + 1)), self.yaw_search_level


# The paper's sizes; its pose optimizer on plain GP features, as the public code's default (TransV1G2SP): with the
# transformer inside each of the six updates a query takes 2.5 times as long (docs/findings.md, "The paper
# configuration's serving time").
PAPER = SeedConfig(name="paper", ground_hw=(256, 1024), sat_px=512, sat_m_per_px=0.2, width=64, heads=8,
                   optimizer_dim=128, window=8, optimizer_input="gp")
CPU = SeedConfig()


def torch_device(name: str | None = None) -> torch.device:
    """The torch device ``name`` means ("cpu", "cuda", "cuda:1"; None: ``$CVLOOP_DEVICE``, else "cpu"); an error
    that says so when it is not there."""
    import os

    name = name or os.environ.get("CVLOOP_DEVICE") or "cpu"
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError):
        raise CvloopError(f"device {name!r}: not a torch device ('cpu', 'cuda', 'cuda:1')") from None
    if dev.type == "cuda" and (not torch.cuda.is_available() or (dev.index or 0) >= torch.cuda.device_count()):
        raise CvloopError(f"device {name!r}: no such CUDA device here ({torch.cuda.device_count()} visible)")
    if dev.type not in ("cpu", "cuda"):
        raise CvloopError(f"device {name!r}: the seed model runs on 'cpu' or 'cuda'")
    return dev


def mean_cosine(f: torch.Tensor, s: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """Mean over the seen cells (mask ``m`` [B, 1, H, W]) of the cosine between unit-length feature maps
    ``f`` and ``s`` [B, C, H, W]: [B]."""
    return ((f * s).sum(1, keepdim=True) * m).sum((1, 2, 3)) / m.sum((1, 2, 3)).clamp(min=1.0)


def rotate_overhead(f: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Overhead maps [N, C, H, W] (u east, v south, square cells) rotated about their centre: the map a
    vehicle at the centre would see with its yaw larger by ``angle`` [N] rad (counter-clockwise)."""
    return move_overhead(f, angle)


def move_overhead(f: torch.Tensor, angle: torch.Tensor, shift_m: torch.Tensor | None = None,
                  half_m: float = 1.0) -> torch.Tensor:
    """Overhead maps [N, C, H, W] (u east, v south, square cells, ``half_m`` [m] from the centre to an edge) of a
    vehicle at the centre, moved rigidly: the map it would see with its yaw larger by ``angle`` [N] rad
    (counter-clockwise) and its position moved by ``shift_m`` [N, 2] (east, north) [m] (None: not moved). A cell
    x (east, north) of the result reads the input at R(-angle) (x - shift); what comes from outside is zero."""
    c, s = torch.cos(angle), torch.sin(angle)
    A = torch.stack([torch.stack([c, -s], 1), torch.stack([s, c], 1)], 1)  # [N, 2, 2] on (column, row) in [-1, 1]
    if shift_m is None:
        off = torch.zeros_like(A[..., 0])
    else:
        shift = torch.stack([shift_m[:, 0], -shift_m[:, 1]], 1) / half_m  # rows run south
        off = -(A @ shift[..., None])[..., 0]
    theta = torch.cat([A, off[..., None]], 2)
    grid = F.affine_grid(theta, list(f.shape), align_corners=False)
    return F.grid_sample(f, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def repeat_moved(moved_from: tuple | None, P: int) -> tuple | None:
    """``SeedModel.optimizer_view``'s ``moved_from`` with each query repeated ``P`` times (as ``repeat_interleave``)."""
    if moved_from is None:
        return None
    syn0, yaw0 = moved_from
    syn = {lv: (f.repeat_interleave(P, 0), m.repeat_interleave(P, 0)) for lv, (f, m) in syn0.items()}
    return syn, yaw0.repeat_interleave(P, 0)


class SeedModel(nn.Module):
    def __init__(self, cfg: SeedConfig = CPU) -> None:
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.ground_net = VGGUNet(w, image_weight=cfg.image_weight)
        self.sat_net = VGGUNet(w, with_uncertainty=True, image_weight=cfg.image_weight)
        self.attention = GeometryGuidedCrossAttention(4 * w, cfg.heads, cfg.radius) if cfg.use_transformer else None
        chans = {8: 4 * w, 4: 2 * w, 2: w}
        # Decoder: lift F_g2s to the finer levels, with that level's GP features beside it.
        self.lift = nn.ModuleDict(
            {
                str(lv): nn.Sequential(
                    nn.Conv2d(chans[lv * 2] + chans[lv], chans[lv], 3, padding=1),
                    nn.ReLU(inplace=True),
                    nn.Conv2d(chans[lv], chans[lv], 3, padding=1),
                )
                for lv in (4, 2)
            }
        )
        # The optimizer at 1/2 embeds with stride 2 (its map is 4x the 1/4 level's).
        self.optimizers = nn.ModuleDict(
            {
                str(lv): NeuralPoseOptimizer(
                    (chans[lv] + (IMAGE_CHANNELS if self._imaged(lv) else 0)) * (2 if cfg.optimizer_features else 1)
                    + (2 if cfg.optimizer_coords else 0)
                    + (2 if cfg.optimizer_gradient else 0)
                    + (2 * cfg.optimizer_heading_profile + 1 if cfg.optimizer_heading_profile else 0),
                    cfg.optimizer_dim,
                    2,
                    cfg.heads // 2 or 1,
                    cfg.window,
                    stride=2 if lv == 2 else 1,
                    capped=cfg.update_cap,
                )
                for lv in LEVELS
            }
        )

    # -- synthesis -------------------------------------------------------------------------------
    def _grid(self, level: int, device, sat_px: int | None = None) -> torch.Tensor:
        """The overhead grid of a level for a satellite input of ``sat_px`` (default: the config's)."""
        n = (sat_px or self.cfg.sat_px) // level
        return overhead_grid(n, n, self.cfg.sat_m_per_px * level, device=device)

    def cell_coords(self, level: int, yaw: torch.Tensor, t: torch.Tensor, sat_px: int | None = None) -> torch.Tensor:
        """Each cell of a level's grid in the frame of the pose (yaw [B], t [B, 2]): (forward, left) over the
        grid's half width, [B, 2, n, n]."""
        grid = self._grid(level, yaw.device, sat_px)  # [n, n, 2] east, north [m]
        half = 0.5 * grid.shape[0] * self.cfg.sat_m_per_px * level
        d = grid[None] - t[:, None, None, :]
        c, s = torch.cos(yaw)[:, None, None], torch.sin(yaw)[:, None, None]
        fwd, left = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
        return torch.stack([fwd, left], dim=1) / half

    def project(self, fg, K, R_cv, t_vc, yaw, t, level: int, sat_px: int | None = None):
        """The plain geometry-projected ground features of one level at pose (yaw, t), unit length per
        seen cell: (features [B, C, n, n], mask [B, 1, n, n])."""
        feat = fg[LEVELS.index(level)]
        u, v, z = project_cells(
            scale_intrinsics(K, 1.0 / level), R_cv, t_vc, yaw, t, self._grid(level, feat.device, sat_px)
        )
        gp, mask = sample_cells(feat, u, v, z)
        return F.normalize(gp, dim=1) * mask, mask

    def synthesize(self, fg, K, R_cv, t_vc, yaw, t, upto: int, sat_px: int | None = None):
        """F_g2s at levels 8 .. ``upto`` for pose (yaw, t): dict level -> (features, mask)."""
        out = {}
        prev = None
        for lv in LEVELS:
            feat = fg[LEVELS.index(lv)]
            Kl = scale_intrinsics(K, 1.0 / lv)
            u, v, z = project_cells(Kl, R_cv, t_vc, yaw, t, self._grid(lv, feat.device, sat_px))
            gp, mask = sample_cells(feat, u, v, z)
            if lv == 8:
                if self.attention is not None:
                    f = self.attention(gp, feat, u, mask)  # keys from the columns around each cell's u
                else:
                    f = gp
            else:
                up = F.interpolate(prev, size=gp.shape[-2:], mode="bilinear", align_corners=False)
                f = self.lift[str(lv)](torch.cat([up, gp], dim=1)) * mask
            f = F.normalize(f, dim=1) * mask
            out[lv] = (f, mask)
            prev = f
            if lv == upto:
                break
        return out

    def start_translation(self, fg, fs, us, K, R_cv, t_vc, yaw0, search_m: float | None = None,
                          sat_px: int | None = None, syn0: dict | None = None) -> torch.Tensor:
        """Where the pose optimizer starts (``cfg.optimizer_start``): [B, 2] (east, north) [m] from the tile
        centre; zero for "prior", the read-out's peak at the prior's heading ``yaw0`` for "readout" (not
        differentiated; ``syn0``: the synthesis at (yaw0, t = 0) when one is at hand, else made here)."""
        if self.cfg.optimizer_start == "prior":
            return torch.zeros(yaw0.shape[0], 2, dtype=fs[0].dtype, device=fs[0].device)
        with torch.no_grad():
            lv = LEVELS[-1]
            if syn0 is not None and lv in syn0:
                scores = self._correlate(syn0[lv][0].detach(), syn0[lv][1], fs, us, lv, search_m)
            else:
                scores = self.level_scores(fg, fs, us, K, R_cv, t_vc, yaw0, search_m, sat_px)[lv]
            return self.readout_translation(scores)

    def start_synthesis(self, fg, K, R_cv, t_vc, yaw0, sat_px: int | None = None) -> dict | None:
        """The synthesis at (``yaw0``, t = 0) that ``cfg.optimizer_g2s_warp`` moves to each update's pose (down to
        the read-out's level when the start read-out can use it too): level -> (features, mask); None when off."""
        cfg = self.cfg
        if not cfg.optimizer_g2s_warp:
            return None
        upto = LEVELS[-1] if cfg.optimizer_start == "readout" else min(cfg.optimizer_g2s_levels)
        zero = torch.zeros(yaw0.shape[0], 2, dtype=yaw0.dtype, device=yaw0.device)
        return self.synthesize(fg, K, R_cv, t_vc, yaw0, zero, upto=upto, sat_px=sat_px)

    def round_restart(self, fg, fs, us, K, R_cv, t_vc, search_m: float | None = None, sat_px: int | None = None):
        """:meth:`optimize_pose`'s ``restart`` under ``cfg.round_readout``: yaw [B] -> the read-out's translation
        at that heading [B, 2] (:meth:`start_translation`); None when off."""
        if not self.cfg.round_readout:
            return None
        return lambda yaw: self.start_translation(fg, fs, us, K, R_cv, t_vc, yaw, search_m, sat_px)

    def readout_translation(self, scores: torch.Tensor, level: int = LEVELS[-1]) -> torch.Tensor:
        """Scores [B, N, N] over cells of ``level`` (default the read-out's) -> their sub-pixel peak as a translation
        [B, 2] (east, north) [m]."""
        best = subpixel_argmax(scores.detach())  # (du, dv) px
        mpp = self.cfg.sat_m_per_px * level
        return torch.stack([best[:, 0] * mpp, -best[:, 1] * mpp], dim=1)

    def _imaged(self, level: int) -> bool:
        """Whether the pose optimizer at ``level`` reads the fixed image channels (``cfg.optimizer_image``)."""
        return self.cfg.optimizer_image > 0 and level in self.cfg.optimizer_image_levels

    def optimizer_inputs(self, fg, fs, ground, sat):
        """The ground and satellite feature levels the pose optimizer reads (``cfg.optimizer_image``): ``fg``,
        ``fs`` themselves, each level of ``cfg.optimizer_image_levels`` beside the fixed image channels of
        ``ground`` / ``sat``."""
        b = self.cfg.optimizer_image
        if b <= 0:
            return fg, fs
        idx = [i for i, lv in enumerate(LEVELS) if self._imaged(lv)]
        out = []
        for feats, img in ((fg, ground), (fs, sat)):
            mixed = dict(zip(idx, beside_image_channels([feats[i] for i in idx], img, b)))
            out.append([mixed.get(i, f) for i, f in enumerate(feats)])
        return tuple(out)

    def optimize_pose(self, fg, fs, K, R_cv, t_vc, yaw0, sat_px: int, t0: torch.Tensor | None = None,
                      syn0: dict | None = None, restart=None):
        """The pose optimizer's updates from (yaw0 [B], ``t0`` [B, 2] [m]; None: 0, the prior), coarse to fine over
        the levels of ``cfg.optimizer_levels`` for ``cfg.iterations`` rounds: (final yaw [B], poses: one [B, 3] =
        (yaw - yaw0 [deg], tx, ty [m]) after each update). ``syn0``: :meth:`start_synthesis` when at hand (made here
        when ``cfg.optimizer_g2s_warp`` needs it). ``restart`` (yaw [B] -> t [B, 2], ``cfg.round_readout``): where
        each round after the first starts, given the heading the previous one reached."""
        cfg = self.cfg
        if cfg.optimizer_g2s_warp and syn0 is None:
            syn0 = self.start_synthesis(fg, K, R_cv, t_vc, yaw0, sat_px)
        moved = None if syn0 is None else (syn0, yaw0)
        yaw = yaw0.clone()
        t = torch.zeros(yaw0.shape[0], 2, dtype=fs[0].dtype, device=fs[0].device) if t0 is None else t0.clone()
        poses = []
        levels = [lv for lv in LEVELS if lv in cfg.optimizer_levels]  # coarse to fine
        for rnd in range(cfg.iterations):
            if rnd and restart is not None:
                t = restart(yaw.detach())
            for lv in levels:
                f, m = self.optimizer_view(fg, K, R_cv, t_vc, yaw, t, lv, sat_px, moved)
                r = (f - fs[LEVELS.index(lv)]) * m
                extra = [f] if cfg.optimizer_features else []
                if cfg.optimizer_gradient:
                    extra.append(self.heading_terms(fg, K, R_cv, t_vc, yaw, t, lv, sat_px, r, m, moved))
                if cfg.optimizer_heading_profile:
                    fs_lv = fs[LEVELS.index(lv)]
                    extra.append(self.heading_profile(fg, fs_lv, K, R_cv, t_vc, yaw, t, lv, sat_px, f, m, moved))
                if cfg.optimizer_coords:
                    extra.append(self.cell_coords(lv, yaw.detach(), t.detach(), sat_px) * m)
                d = self.optimizers[str(lv)](torch.cat([r, *extra], dim=1), m)  # (dyaw deg, dx, dy)
                yaw = yaw + torch.deg2rad(d[:, 0])
                t = t + d[:, 1:]
                poses.append(torch.cat([torch.rad2deg(yaw - yaw0)[:, None], t], dim=1))
        return yaw, poses

    def optimizer_view(self, fg, K, R_cv, t_vc, yaw, t, level: int, sat_px: int | None = None,
                       moved_from: tuple | None = None):
        """What the pose optimizer compares with the satellite features at pose (yaw, t) and ``level``
        (``cfg.optimizer_input``, ``cfg.optimizer_g2s_levels``): (features [B, C, n, n], mask [B, 1, n, n]).
        ``moved_from`` = (:meth:`start_synthesis`, its yaw0 [B]), with ``cfg.optimizer_g2s_warp``: a F_g2s level's
        view is that synthesis moved rigidly to (yaw, t); without it, the synthesis at (yaw, t) itself."""
        cfg = self.cfg
        if cfg.optimizer_input == "gp" and level not in cfg.optimizer_g2s_levels:
            return self.project(fg, K, R_cv, t_vc, yaw, t, level, sat_px)
        if cfg.optimizer_g2s_warp and moved_from is not None:
            syn0, yaw0 = moved_from
            f0, m0 = syn0[level]
            half = 0.5 * f0.shape[-1] * cfg.sat_m_per_px * level
            f = move_overhead(f0, yaw - yaw0, t, half)
            m = (move_overhead(m0, yaw - yaw0, t, half) > 0.5).to(f.dtype)
            return F.normalize(f, dim=1) * m, m
        return self.synthesize(fg, K, R_cv, t_vc, yaw, t, upto=level, sat_px=sat_px)[level]

    def heading_terms(self, fg, K, R_cv, t_vc, yaw, t, level: int, sat_px: int | None, r, m,
                      moved_from: tuple | None = None) -> torch.Tensor:
        """The per-cell Gauss-Newton terms of the heading for residual ``r`` [B, C, n, n] (see
        ``SeedConfig.optimizer_gradient``): [B, 2, n, n] = (g, h) x ``GRADIENT_SCALE``, zero where unseen."""
        d = math.radians(GRADIENT_STEP_DEG)
        fp, mp = self.optimizer_view(fg, K, R_cv, t_vc, yaw + d, t, level, sat_px, moved_from)
        fm, mm = self.optimizer_view(fg, K, R_cv, t_vc, yaw - d, t, level, sat_px, moved_from)
        m = m * mp * mm
        J = (fp - fm) / (2.0 * GRADIENT_STEP_DEG) * m
        g = (r * J).sum(1, keepdim=True)
        h = (J * J).sum(1, keepdim=True)
        return torch.cat([g, h], dim=1) * GRADIENT_SCALE

    def heading_profile(self, fg, fs_level, K, R_cv, t_vc, yaw, t, level: int, sat_px: int | None, f,
                        m, moved_from: tuple | None = None) -> torch.Tensor:
        """Per cell, the cosine of the optimizer's view at yaw + k x ``PROFILE_STEP_DEG`` (k = -n..n, n =
        ``cfg.optimizer_heading_profile``; ``f``, ``m`` are the view at k = 0) with the level's satellite
        features ``fs_level`` [B, C, n, n]: [B, 2n + 1, cells, cells], zero where unseen at that heading or at yaw."""
        n = self.cfg.optimizer_heading_profile
        ks = [k for k in range(-n, n + 1) if k]
        B = yaw.shape[0]
        rep = lambda x: x.repeat_interleave(len(ks), 0)  # noqa: E731
        d = torch.tensor([math.radians(k * PROFILE_STEP_DEG) for k in ks], dtype=yaw.dtype, device=yaw.device)
        fk, mk = self.optimizer_view([rep(x) for x in fg], rep(K), R_cv, t_vc, (yaw[:, None] + d).reshape(-1), rep(t),
                                     level, sat_px, repeat_moved(moved_from, len(ks)))
        ck = ((fk * rep(fs_level)).sum(1, keepdim=True) * mk).reshape(B, len(ks), *fk.shape[-2:])
        c0 = (f * fs_level).sum(1, keepdim=True)
        return torch.cat([ck[:, :n], c0, ck[:, n:]], dim=1) * m

    # -- forward -----------------------------------------------------------------------------------
    def forward(
        self,
        ground,
        sat,
        K,
        R_cv,
        t_vc,
        yaw0,
        search_m: float | None = None,
        aux_levels: tuple = (),
        score_yaw: torch.Tensor | None = None,
        probe: tuple | None = None,
        yaw_search: tuple | None = None,
        basin: tuple | None = None,
        yaw_range_deg: float | None = None,
        start_pull: tuple | None = None,
    ):
        """Returns dict: ``poses`` (list of [B, 3] = (yaw - yaw0 [deg], tx, ty [m]) after each update),
        ``yaw`` [B] final yaw, ``scores`` [B, N, N] correlation over the search window, ``t`` [B, 2]
        the read-out translation [m] (east, north), ``prob`` [B, N, N], and ``level_scores`` (level ->
        scores) for each coarser level in ``aux_levels`` (training supervises them; see ``train``).

        The network is fully convolutional: ``sat`` may be larger than ``cfg.sat_px`` (same m/px) to
        search further; ``search_m`` (default ``cfg.search_m``) is the correlation's half range.
        ``score_yaw`` [B] (training only, ``TrainConfig.triplet_at = "truth"``): correlate at this yaw
        instead of the optimizer's estimate. ``probe`` (training only, ``TrainConfig.rotation_negatives``):
        (yaws [B, P], t [B, 2]); adds ``probe`` (level -> [B, P]), the mean cosine of the features
        synthesised at each (yaw, t) with the satellite features (see ``aligned_cosine``); ``basin`` (training
        only, ``TrainConfig.heading_basin``): (yaws [B, P], t [B, 2], levels); adds ``basin`` (level -> [B, P] for
        those levels), the same of what the pose optimizer compares (see ``basin_cosine``). ``yaw_search``
        (deltas [deg], level): after the optimizer, the heading is re-picked by :meth:`search_yaw`. ``start_pull``
        (training only, ``TrainConfig.start_toward_truth``): (shares [B], t [B, 2] the true translation [m]); the
        pose optimizer starts that share of the way from :meth:`start_translation` to ``t``.
        ``yaw_range_deg`` (serving: half the query's stated heading range): the final heading is kept within
        ``yaw0`` +- that before the translation read-out, since the query says the truth lies there; a fix told
        its heading to +-1 deg then correlates within 1 deg of it, wherever the optimizer's updates went; at or
        below ``cfg.heading_kept_within_deg`` the heading stays ``yaw0``."""
        fg = self.ground_net(ground)
        fs, us = self.sat_net(sat)
        S = sat.shape[-1]
        syn0 = self.start_synthesis(fg, K, R_cv, t_vc, yaw0, S)
        t0 = self.start_translation(fg, fs, us, K, R_cv, t_vc, yaw0, search_m, S, syn0)
        if start_pull is not None:
            t0 = t0 + start_pull[0][:, None] * (start_pull[1] - t0)
        fg_o, fs_o = self.optimizer_inputs(fg, fs, ground, sat)
        restart = self.round_restart(fg, fs, us, K, R_cv, t_vc, search_m, S)
        yaw, poses = self.optimize_pose(fg_o, fs_o, K, R_cv, t_vc, yaw0, S, t0, syn0, restart)
        if yaw_search is not None:
            yaw = self.search_yaw(fg, fs, us, K, R_cv, t_vc, yaw, yaw_search[0], yaw_search[1], search_m, S)
        if yaw_range_deg is not None:
            bound = 0.0 if yaw_range_deg <= self.cfg.heading_kept_within_deg else math.radians(yaw_range_deg)
            yaw = yaw0 + (yaw - yaw0).clamp(-bound, bound)
        level_scores = self.level_scores(
            fg, fs, us, K, R_cv, t_vc, yaw if score_yaw is None else score_yaw, search_m, S, (*aux_levels, LEVELS[-1])
        )
        scores = level_scores.pop(LEVELS[-1])
        t_hat = self.readout_translation(scores)
        out = {
            "poses": poses,
            "yaw": yaw,
            "scores": scores,
            "prob": probability(scores.detach()),
            "t": t_hat,
            "level_scores": level_scores,
        }
        if probe is not None:
            out["probe"] = self.aligned_cosine(fg, fs, K, R_cv, t_vc, probe[0], probe[1], S)
        if basin is not None:
            moved = None if syn0 is None else (syn0, yaw0)
            out["basin"] = self.basin_cosine(fg_o, fs_o, K, R_cv, t_vc, basin[0], basin[1], S, basin[2], moved)
        return out

    def search_yaw(self, fg, fs, us, K, R_cv, t_vc, yaw, deltas_deg, level: int, search_m: float | None = None,
                   sat_px: int | None = None) -> torch.Tensor:
        """A rotation search around ``yaw`` [B]: the candidate yaw + delta (``deltas_deg``, evenly spaced)
        whose correlation peak at ``level`` is highest, refined between its neighbours by a quadratic fit
        of the peak scores; [B]. The features are synthesised once, at ``yaw``; each candidate's are
        that map rotated by its delta about the vehicle (the grid centre, t = 0) — what synthesis at the
        candidate yaw gives up to resampling and the decoder's convolutions — at a fraction of the cost."""
        B = yaw.shape[0]
        d = torch.as_tensor(deltas_deg, dtype=yaw.dtype, device=yaw.device)
        P = d.shape[0]
        zero = torch.zeros(B, 2, dtype=yaw.dtype, device=yaw.device)
        f, m = self.synthesize(fg, K, R_cv, t_vc, yaw, zero, upto=level, sat_px=sat_px)[level]
        rot = torch.deg2rad(d).repeat(B)
        fr, mr = rotate_overhead(f.repeat_interleave(P, 0), rot), rotate_overhead(m.repeat_interleave(P, 0), rot)
        sc = self._correlate(fr, (mr > 0.5).to(fr.dtype), fs, us, level, search_m)
        peak = sc.flatten(1).max(1).values.reshape(B, P)
        i = peak.argmax(1)
        shift = torch.zeros(B, dtype=yaw.dtype, device=yaw.device)
        inner = (i > 0) & (i < P - 1)
        if P >= 3 and bool(inner.any()):
            j = i.clamp(1, P - 2)
            a, c0, c = (peak.gather(1, (j + k)[:, None])[:, 0] for k in (-1, 0, 1))
            den = a - 2 * c0 + c
            frac = torch.where(den.abs() > 1e-12, 0.5 * (a - c) / den, torch.zeros_like(den)).clamp(-0.5, 0.5)
            shift = torch.where(inner, frac * (d[1] - d[0]), shift)
        return yaw + torch.deg2rad(d[i] + shift)

    def aligned_cosine(self, fg, fs, K, R_cv, t_vc, yaws, t, sat_px: int | None = None) -> dict:
        """Mean cosine over the seen cells between the ground features synthesised at each pose
        (``yaws`` [B, P] with ``t`` [B, 2]) and the satellite features, per level: level -> [B, P].
        At the true t, a feature that tells headings apart scores highest at the true yaw."""
        B, P = yaws.shape

        def rep(x):
            return x.repeat_interleave(P, 0)

        syn = self.synthesize(
            [rep(f) for f in fg], rep(K), R_cv, t_vc, yaws.reshape(-1), rep(t), upto=LEVELS[-1], sat_px=sat_px
        )
        out = {}
        for lv in LEVELS:
            f, m = syn[lv]
            out[lv] = mean_cosine(f, rep(fs[LEVELS.index(lv)]), m).reshape(B, P)
        return out

    def basin_cosine(self, fg, fs, K, R_cv, t_vc, yaws, t, sat_px: int | None = None,
                     levels: tuple[int, ...] = LEVELS, moved_from: tuple | None = None) -> dict:
        """Mean cosine over the seen cells between what the pose optimizer compares at each pose (``yaws``
        [B, P] with ``t`` [B, 2]; :meth:`optimizer_view`, ``moved_from`` as there) and the satellite features, per
        level in ``levels``: level -> [B, P]."""
        B, P = yaws.shape

        def rep(x):
            return x.repeat_interleave(P, 0)

        fgr, Kr, tr = [rep(f) for f in fg], rep(K), rep(t)
        out = {}
        for lv in levels:
            f, m = self.optimizer_view(fgr, Kr, R_cv, t_vc, yaws.reshape(-1), tr, lv, sat_px,
                                       repeat_moved(moved_from, P))
            out[lv] = mean_cosine(f, rep(fs[LEVELS.index(lv)]), m).reshape(B, P)
        return out

    def search_radius(self, level: int, search_m: float | None = None) -> int:
        """Half size [cells] of the correlation's search window at ``level``."""
        mpp = self.cfg.sat_m_per_px * level
        return max(1, int(math.ceil((self.cfg.search_m if search_m is None else search_m) / mpp)))

    def level_scores(self, fg, fs, us, K, R_cv, t_vc, yaw, search_m: float | None = None, sat_px: int | None = None,
                     levels: tuple = (LEVELS[-1],)) -> dict:
        """Correlation scores [B, N, N] per level in ``levels``: the features synthesised at the estimated
        yaw and t = 0 slid over the satellite features. The finest level (the read-out) is
        uncertainty-guided when the configuration says so; the U map lives only there."""
        B = yaw.shape[0]
        zero = torch.zeros(B, 2, dtype=yaw.dtype, device=yaw.device)
        syn = self.synthesize(fg, K, R_cv, t_vc, yaw, zero, upto=min(levels), sat_px=sat_px)
        return {lv: self._correlate(*syn[lv], fs, us, lv, search_m) for lv in levels}

    def _correlate(self, f, m, fs, us, lv: int, search_m: float | None = None) -> torch.Tensor:
        """Scores [B, N, N] of the central template of ``f`` (mask ``m``) synthesised at t = 0, slid over
        the satellite features of level ``lv`` (uncertainty-guided at the read-out level if configured)."""
        radius = self.search_radius(lv, search_m)
        n = f.shape[-1]
        h = n - 2 * radius
        if h < 4:
            raise ValueError("the tile is too small for the search range")
        c0 = (n - h) // 2
        tmpl, tm = f[..., c0 : c0 + h, c0 : c0 + h], m[..., c0 : c0 + h, c0 : c0 + h]
        sat = fs[LEVELS.index(lv)]
        B = sat.shape[0]
        if f.shape[0] != B:  # several templates per query (a rotation search): the map transformed once
            P = f.shape[0] // B
            scores = masked_ncc(
                sat[:, None], tmpl.reshape(B, P, *tmpl.shape[1:]), tm.reshape(B, P, *tm.shape[1:]), radius
            )
            scores, us = scores.reshape(B * P, *scores.shape[2:]), us.repeat_interleave(P, 0)
        else:
            scores = masked_ncc(sat, tmpl, tm, radius)
        if lv == LEVELS[-1] and self.cfg.use_uncertainty:
            scores = uncertainty_guided(scores, us, radius)
        return scores
