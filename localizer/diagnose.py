"""Training health of a seed checkpoint: do its features and its pose optimizer point at the truth?

``python -m localizer.diagnose CHECKPOINT [--n 48] [--seed 4242] [--split NAME] [--shifts] [--out FILE.json]``; in
place of a checkpoint, a training config (``cpu``, ``paper`` or a TOML file) with optional ``--set FIELD=VALUE``
changes to its model (e.g. ``ground_hw=128,512``): a random-weight model of that configuration, whose data-only
rows (the image channels', which no weight enters) measure what inputs of that size hold.

On pairs drawn like training pairs (the train split's worlds and capture times, another seed; or, with
``--split``, ``--n`` queries of a stored split, as training's validation renders them), per
feature level: the ground features are synthesised at the true pose moved by -10 .. +10 (degrees of
heading, or metres east) and compared with the satellite features (the mean cosine over the seen
cells); ``*_peak_at_truth`` is the share of pairs whose best offset is the true one (0). With 11
offsets, features that carry nothing score ~1/11. The pose optimizer: the correlation of its final
(d_yaw, d_east, d_north) with the truth's, and the share of headings within 1 deg against the prior's.
``view_yaw_peak_at_truth``: the same landscape of what the pose optimizer compares (``SeedModel.optimizer_view``)
with the translation at the truth, at the prior's (t = 0: where the paper's optimizer starts) and at the
correlation read-out's at the prior's heading (``SeedConfig.optimizer_start = "readout"``): whether the heading
is visible from where the optimizer starts. ``image_view_yaw_peak_at_truth``: the same, of fixed image features
(local-contrast-normalised grey and its gradients, :func:`localizer.backbone.image_channels`, average-pooled to
the level, compared by masked normalised cross-correlation): how much heading the data and the geometry
projection carry from each translation before anything is learned; learned features below it have lost signal
that the pixels hold.
``*view_yaw_uphill``: of the same two landscapes, per distance o from the true heading (2 .. 10 deg), the share of
(pair, +-o) where one 2 deg step towards the truth raises the match: whether a local reading of the view leads to
the truth from there (0.5: no slope); a view may peak at the truth and give no slope from a few degrees off.
``view_heading_at_shift`` (with ``--shifts``): per level, the share of pairs whose best heading over -8 .. +8 deg
in 1 deg steps of that view (the learned one) lies within 1 deg of the truth, with the translation at the truth
moved by d m along the road (``along``; d = 0: at the truth) or across it (``across``), each pair's side drawn at
random: which translation error the heading the view shows survives.
``heading_*_after_update``: the share of headings within 1 deg (and the median error) after each of the pose
optimizer's updates (coarse to fine, ``SeedConfig.iterations`` rounds); ``heading_within_1deg_without_level``: the
final share with one level's optimizer making no update: which levels move the heading;
``heading_*_from_true_translation``: the same with the optimizer started at the true translation (its heading
once the translation is right).
``readout_at_true_heading``: along and across the road, the correlation read-out with the heading given (the truth's,
t = 0), so that no heading error moves its peak: the model's own (``learned``: F_g2s with the uncertainty map, as
served), the plain geometry-projected learned features of the read-out level without the transformer or the map
(``learned_gp``), and the fixed image channels projected and pooled alike (``image``) or at the tile's own cells
(``image_fine``, twice as fine); shares of pairs within 1 m
longitudinally and laterally, and the medians. Learned features below the image channels along the road have lost
signal that the pixels hold.
``image_gauss_newton``: how wide the basin of those fixed features' residual is along the heading. With the
translation known, from priors within +-2 / +-5 / +-10 deg of the true heading, ``GN_STEPS`` Gauss-Newton
steps on the residual energy of the unit-length image channels (the derivative by central difference over
+-1 deg), per level: the share of headings within 1 deg after them, against the priors' own share. A pose
optimizer that reads the residual locally can do no better than its basin without features of a wider one.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

import frames
from localizer.backbone import image_channels
from localizer.correlation import masked_ncc
from localizer.model import LEVELS, SeedModel, mean_cosine
from localizer.projection import camera_matrices, project_cells, sample_cells, scale_intrinsics

OFFSETS = np.arange(-10.0, 10.5, 2.0)
SHIFT_HEADINGS = np.arange(-8.0, 8.5, 1.0)
SHIFTS_M = {"along": (0.0, 2.0, 8.0), "across": (0.5, 1.0, 2.0)}
BASIN_RANGES_DEG = (2.0, 5.0, 10.0)
GN_STEPS = 8
GN_MAX_STEP_DEG = 3.0  # each Gauss-Newton step bounded, as a trust region


def masked_ncc_cells(a: torch.Tensor, b: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """Normalised cross-correlation of maps ``a`` and ``b`` [B, C, H, W] over the cells of mask ``m``
    [B, 1, H, W] and all channels: [B]."""
    w = m.sum((1, 2, 3)).clamp(min=1.0) * a.shape[1]
    da = (a - ((a * m).sum((1, 2, 3)) / w)[:, None, None, None]) * m
    db = (b - ((b * m).sum((1, 2, 3)) / w)[:, None, None, None]) * m
    return (da * db).sum((1, 2, 3)) / (da.pow(2).sum((1, 2, 3)).sqrt() * db.pow(2).sum((1, 2, 3)).sqrt() + 1e-9)


def uphill(curves: np.ndarray) -> dict:
    """Landscapes [N, len(OFFSETS)] over ``OFFSETS`` -> {o: the share of (pair, +-o) whose match rises one step
    towards offset 0} for o = 2, 4, .. (see the module doc)."""
    out = {}
    for o in OFFSETS[OFFSETS > 0]:
        i, j = np.flatnonzero(np.isclose(OFFSETS, o))[0], np.flatnonzero(np.isclose(OFFSETS, -o))[0]
        ups = np.concatenate([curves[:, i - 1] > curves[:, i], curves[:, j + 1] > curves[:, j]])
        out[f"{o:g}"] = float(np.mean(ups))
    return out


def landscape_peaks(model: SeedModel, ground, sat, K, yaw0, target, R_cv, t_vc) -> dict:
    """Best offset per pair: {(level, "yaw" | "east" | "view_*" | "image_view_*"): [B] offsets}, and the views'
    landscapes {(level, "curve_view_*" | "curve_image_view_*"): [B, len(OFFSETS)]} (see the module doc)."""
    fg = model.ground_net(ground)
    fs, us = model.sat_net(sat)
    yaw_true = yaw0 + torch.deg2rad(target[:, 0])
    t_true = target[:, 1:]
    S = sat.shape[-1]
    t_readout = model.readout_translation(model.level_scores(fg, fs, us, K, R_cv, t_vc, yaw0, None, S)[LEVELS[-1]])
    starts = {"truth": t_true, "prior": torch.zeros_like(t_true), "readout": t_readout}
    fg_o, fs_o = model.optimizer_inputs(fg, fs, ground, sat)
    img_g, img_s = image_channels(ground), image_channels(sat)
    out = {}
    for lv in LEVELS:
        s, s_o = fs[LEVELS.index(lv)], fs_o[LEVELS.index(lv)]
        for name, t in starts.items():
            cos = []
            for o in OFFSETS:
                f, m = model.optimizer_view(fg_o, K, R_cv, t_vc, yaw_true + float(np.deg2rad(o)), t, lv, S)
                cos.append(mean_cosine(f, s_o, m))
            out[(lv, "curve_view_" + name)] = torch.stack(cos, 1).numpy()
            out[(lv, "view_" + name)] = OFFSETS[out[(lv, "curve_view_" + name)].argmax(1)]
        g_lv, s_lv = F.avg_pool2d(img_g, lv), F.avg_pool2d(img_s, lv)
        for name, t in starts.items():
            ncc = []
            for o in OFFSETS:
                u, v, z = project_cells(scale_intrinsics(K, 1.0 / lv), R_cv, t_vc, yaw_true + float(np.deg2rad(o)), t,
                                        model._grid(lv, ground.device, sat.shape[-1]))
                g, m = sample_cells(g_lv, u, v, z)
                ncc.append(masked_ncc_cells(g, s_lv, m))
            out[(lv, "curve_image_view_" + name)] = torch.stack(ncc, 1).numpy()
            out[(lv, "image_view_" + name)] = OFFSETS[out[(lv, "curve_image_view_" + name)].argmax(1)]
        for kind in ("yaw", "east"):
            cos = []
            for o in OFFSETS:
                yaw, t = yaw_true, t_true.clone()
                if kind == "yaw":
                    yaw = yaw_true + float(np.deg2rad(o))
                else:
                    t[:, 0] += float(o)
                f, m = model.synthesize(fg, K, R_cv, t_vc, yaw, t, upto=lv, sat_px=sat.shape[-1])[lv]
                cos.append(mean_cosine(f, s, m))
            out[(lv, kind)] = OFFSETS[torch.stack(cos, 1).argmax(1).numpy()]
    return out


def heading_at_shifts(model: SeedModel, ground, sat, K, yaw0, target, R_cv, t_vc, rng) -> dict:
    """{(level, "along" | "across", d): [B] |best heading - truth| [deg]} of the pose optimizer's view over
    ``SHIFT_HEADINGS`` with the translation at the truth moved by d m (``SHIFTS_M``; see the module doc)."""
    fg = model.ground_net(ground)
    fs, _ = model.sat_net(sat)
    S = sat.shape[-1]
    yaw_true = yaw0 + torch.deg2rad(target[:, 0])
    c, s = torch.cos(yaw_true), torch.sin(yaw_true)
    axes = {"along": torch.stack([c, s], 1), "across": torch.stack([-s, c], 1)}  # forward, left (east, north)
    out = {}
    for kind, shifts in SHIFTS_M.items():
        for d in shifts:
            side = torch.as_tensor(rng.choice([-1.0, 1.0], len(yaw0)), dtype=target.dtype)[:, None]
            t = target[:, 1:] + d * side * axes[kind]
            for lv in LEVELS:
                cos = []
                for o in SHIFT_HEADINGS:
                    f, m = model.optimizer_view(fg, K, R_cv, t_vc, yaw_true + float(np.deg2rad(o)), t, lv, S)
                    cos.append(mean_cosine(f, fs[LEVELS.index(lv)], m))
                out[(lv, kind, d)] = np.abs(SHIFT_HEADINGS[torch.stack(cos, 1).argmax(1).numpy()])
    return out


def readout_at_true_heading(model: SeedModel, ground, sat, K, yaw0, target, R_cv, t_vc) -> dict:
    """{"learned" | "learned_gp" | "image" | "image_fine": [B, 2] (longitudinal, lateral) errors [m] of the read-out
    at the true heading} (see the module doc)."""
    fg = model.ground_net(ground)
    fs, us = model.sat_net(sat)
    yaw_true = yaw0 + torch.deg2rad(target[:, 0])
    S = sat.shape[-1]
    zero = torch.zeros_like(target[:, 1:])
    img_g, img_s = image_channels(ground), image_channels(sat)

    def plain(g_lv, s_lv, lv):  # [B, 2] the peak of the masked NCC of a template projected at the true heading, t = 0
        grid = model._grid(lv, sat.device, S)
        u, v, z = project_cells(scale_intrinsics(K, 1.0 / lv), R_cv, t_vc, yaw_true, zero, grid)
        f, m = sample_cells(g_lv, u, v, z)
        f = F.normalize(f, dim=1) * m
        radius = model.search_radius(lv)
        n, h = f.shape[-1], f.shape[-1] - 2 * radius
        c0 = (n - h) // 2
        scores = masked_ncc(s_lv, f[..., c0:c0 + h, c0:c0 + h], m[..., c0:c0 + h, c0:c0 + h], radius)
        return model.readout_translation(scores, lv)

    lv = LEVELS[-1]
    peaks = {
        "learned": model.readout_translation(model.level_scores(fg, fs, us, K, R_cv, t_vc, yaw_true, None, S)[lv]),
        "learned_gp": plain(fg[LEVELS.index(lv)], fs[LEVELS.index(lv)], lv),
        **{name: plain(F.avg_pool2d(img_g, k), F.normalize(F.avg_pool2d(img_s, k), dim=1), k)
           for name, k in (("image", lv), ("image_fine", 1))},
    }
    out = {}
    for name, t in peaks.items():
        e = frames.pose_errors(t.numpy(), yaw_true.numpy(), target[:, 1:].numpy(), yaw_true.numpy())
        out[name] = np.abs(np.stack([e[0], e[1]], 1))
    return out


def image_gauss_newton(model: SeedModel, ground, sat, K, yaw0, target, R_cv, t_vc, rng) -> dict:
    """Heading errors [deg] after Gauss-Newton on the fixed image channels (see the module doc):
    {(level, range_deg): [B] |error|, (0, range_deg): [B] |prior error|}."""
    yaw_true = yaw0 + torch.deg2rad(target[:, 0])
    t_true = target[:, 1:]
    img_g, img_s = image_channels(ground), image_channels(sat)
    d = float(np.deg2rad(1.0))
    pooled = {lv: (F.avg_pool2d(img_g, lv), F.normalize(F.avg_pool2d(img_s, lv), dim=1)) for lv in LEVELS}
    out = {}
    for r in BASIN_RANGES_DEG:
        off = torch.as_tensor(rng.uniform(-r, r, len(yaw0)), dtype=yaw0.dtype)
        out[(0, r)] = off.abs().numpy()
        for lv in LEVELS:
            g_lv, s_lv = pooled[lv]
            grid = model._grid(lv, ground.device, sat.shape[-1])
            Kl = scale_intrinsics(K, 1.0 / lv)

            def view(yaw):
                g, m = sample_cells(g_lv, *project_cells(Kl, R_cv, t_vc, yaw, t_true, grid))
                return F.normalize(g, dim=1) * m, m

            yaw = yaw_true + torch.deg2rad(off)
            for _ in range(GN_STEPS):
                (f, m), (fp, mp), (fm, mm) = view(yaw), view(yaw + d), view(yaw - d)
                seen = m * mp * mm
                J = (fp - fm) / 2.0 * seen  # per degree
                g = ((f - s_lv) * J).sum((1, 2, 3))
                h = (J * J).sum((1, 2, 3)).clamp(min=1e-9)
                yaw = yaw + torch.deg2rad((-g / h).clamp(-GN_MAX_STEP_DEG, GN_MAX_STEP_DEG))
            out[(lv, r)] = torch.rad2deg(yaw - yaw_true).abs().numpy()
    return out


@torch.inference_mode()
def diagnose(model: SeedModel, batches, seed: int = 0, shifts: bool = False) -> dict:
    """``batches``: iterable of (ground, sat, K, yaw0, target) as :class:`localizer.data.Batch` holds them;
    ``shifts``: also ``view_heading_at_shift`` (306 more views a batch, about three times the landscapes')."""
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    peaks: dict = {}
    basin: dict = {}
    readout: dict = {}
    shifted: dict = {}
    pred, tgt, without, from_truth = [], [], {}, []
    rng = np.random.default_rng(seed)
    side_rng = np.random.default_rng(seed + 1)  # the shifts' sides, apart from the priors ``rng`` draws
    for ground, sat, K, yaw0, target in batches:
        for k, v in landscape_peaks(model, ground, sat, K, yaw0, target, R_cv, t_vc).items():
            peaks.setdefault(k, []).append(v)
        for k, v in image_gauss_newton(model, ground, sat, K, yaw0, target, R_cv, t_vc, rng).items():
            basin.setdefault(k, []).append(v)
        for k, v in readout_at_true_heading(model, ground, sat, K, yaw0, target, R_cv, t_vc).items():
            readout.setdefault(k, []).append(v)
        if shifts:
            for k, v in heading_at_shifts(model, ground, sat, K, yaw0, target, R_cv, t_vc, side_rng).items():
                shifted.setdefault(k, []).append(v)
        pred.append(torch.stack(model(ground, sat, K, R_cv, t_vc, yaw0)["poses"], 1))
        for lv in LEVELS:
            without.setdefault(lv, []).append(poses_without_level(model, lv, ground, sat, K, yaw0, R_cv, t_vc)[-1])
        from_truth.append(poses_from(model, target[:, 1:], ground, sat, K, yaw0, R_cv, t_vc)[-1])
        tgt.append(target)
    updates, t = torch.cat(pred).numpy(), torch.cat(tgt).numpy()  # [N, updates, 3], [N, 3]
    p = updates[:, -1]
    head = np.abs(updates[..., 0] - t[:, None, 0])  # [N, updates] heading errors [deg]
    head_without = {lv: np.abs(torch.cat(v).numpy()[:, 0] - t[:, 0]) for lv, v in without.items()}
    head_from_truth = np.abs(torch.cat(from_truth).numpy()[:, 0] - t[:, 0])
    corr = [float(np.corrcoef(p[:, i], t[:, i])[0, 1]) if p[:, i].std() > 0 else 0.0 for i in range(3)]
    within = lambda key: float(np.mean(np.concatenate(basin[key]) < 1.0))  # noqa: E731
    share_at_truth = lambda key: float(np.mean(np.concatenate(peaks[key]) == 0.0))  # noqa: E731
    gn = {f"+-{r:g}deg": {"prior_within_1deg": within((0, r)), **{f"level_{lv}_within_1deg": within((lv, r))
                                                                   for lv in LEVELS}} for r in BASIN_RANGES_DEG}
    levels = {}
    for lv in LEVELS:
        row = {f"{kind}_peak_at_truth": share_at_truth((lv, kind)) for kind in ("yaw", "east")}
        for view in ("view_", "image_view_"):
            starts = ("truth", "prior", "readout")
            row[f"{view}yaw_peak_at_truth"] = {name: share_at_truth((lv, view + name)) for name in starts}
            row[f"{view}yaw_uphill"] = {name: uphill(np.concatenate(peaks[(lv, "curve_" + view + name)]))
                                        for name in starts}
        if shifts:
            row["view_heading_at_shift"] = {
                kind: {f"{d:g}": float(np.mean(np.concatenate(shifted[(lv, kind, d)]) <= 1.0)) for d in ds}
                for kind, ds in SHIFTS_M.items()}
        levels[str(lv)] = row
    at_truth = {}
    for name, v in readout.items():
        e = np.concatenate(v)
        at_truth[name] = {"longitudinal_within_1m": float(np.mean(e[:, 0] < 1.0)),
                          "lateral_within_1m": float(np.mean(e[:, 1] < 1.0)),
                          "longitudinal_median_m": float(np.median(e[:, 0])),
                          "lateral_median_m": float(np.median(e[:, 1]))}
    return {"n": int(len(t)), "image_gauss_newton": gn, "levels": levels, "readout_at_true_heading": at_truth,
            "optimizer": {"corr_dyaw": corr[0], "corr_deast": corr[1], "corr_dnorth": corr[2],
                          "heading_within_1deg": float(np.mean(np.abs(p[:, 0] - t[:, 0]) < 1.0)),
                          "prior_heading_within_1deg": float(np.mean(np.abs(t[:, 0]) < 1.0)),
                          "heading_within_1deg_after_update": [float(v) for v in np.mean(head < 1.0, axis=0)],
                          "heading_median_deg_after_update": [float(v) for v in np.median(head, axis=0)],
                          "heading_within_1deg_without_level": {str(lv): float(np.mean(e < 1.0))
                                                                for lv, e in head_without.items()},
                          "heading_within_1deg_from_true_translation": float(np.mean(head_from_truth < 1.0)),
                          "heading_median_deg_from_true_translation": float(np.median(head_from_truth))}}


def poses_from(model: SeedModel, t0: torch.Tensor, ground, sat, K, yaw0, R_cv, t_vc) -> list:
    """The pose optimizer's poses (as ``SeedModel.forward``'s) started at translation ``t0`` [B, 2] [m] instead of
    where ``cfg.optimizer_start`` puts it: started at the truth's, what its heading is worth once the translation
    is right."""
    fg = model.ground_net(ground)
    fs, _ = model.sat_net(sat)
    fg_o, fs_o = model.optimizer_inputs(fg, fs, ground, sat)
    return model.optimize_pose(fg_o, fs_o, K, R_cv, t_vc, yaw0, sat.shape[-1], t0)[1]


def poses_without_level(model: SeedModel, level: int, ground, sat, K, yaw0, R_cv, t_vc) -> list:
    """The model's poses (``SeedModel.forward``'s ``poses``) with the pose optimizer of ``level`` making no update
    (its output zeroed by a forward hook; the other levels' optimizers run as trained): what that level adds."""
    handle = model.optimizers[str(level)].register_forward_hook(lambda mod, args, out: torch.zeros_like(out))
    try:
        return model(ground, sat, K, R_cv, t_vc, yaw0)["poses"]
    finally:
        handle.remove()


def _model(name: str, sets: list[str]) -> SeedModel:
    """The checkpoint ``name``'s model, or a random-weight one (torch seed 0) of the config ``name``'s model with
    ``sets`` (FIELD=VALUE) applied."""
    import dataclasses

    from errors import CvloopError
    from localizer.checkpoint import model_from_checkpoint, set_value

    if not (name in ("cpu", "paper") or name.endswith(".toml")):
        if sets:
            raise CvloopError("--set changes a config's model, not a checkpoint's")
        return model_from_checkpoint(name)
    from localizer.train import load_config

    cfg = load_config(name).model
    try:
        cfg = dataclasses.replace(cfg, **{k: set_value(k, v) for k, _, v in (kv.partition("=") for kv in sets)})
    except (TypeError, ValueError, KeyError) as exc:
        raise CvloopError(f"--set {sets}: {exc}") from None
    torch.manual_seed(0)
    return SeedModel(cfg).eval()


def main(argv=None) -> int:
    from errors import CvloopError
    from localizer.data import PairGenerator, split_pairs
    from localizer.overfit import subset
    from localizer.query_splits import SPLIT_WORLDS, load_split

    ap = argparse.ArgumentParser(prog="python -m localizer.diagnose", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a seed checkpoint, or a training config (cpu | paper | FILE.toml): random "
                                       "weights of its model")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="with a config: a field of its model, e.g. ground_hw=128,512 or sat_m_per_px=0.2 (repeatable)")
    ap.add_argument("--n", type=int, default=48, help="pairs (in batches of 8)")
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--split", help="the pairs of this stored split (e.g. val: worlds training never saw), spread "
                                    "over its worlds, instead of training-like ones")
    ap.add_argument("--shifts", action="store_true",
                    help="also the view's heading with the translation moved along / across the road "
                         "(view_heading_at_shift; about three times the landscapes' views)")
    ap.add_argument("--out", help="also write the result as JSON here")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    try:
        model = _model(args.checkpoint, args.set)
        if args.split:
            pairs = split_pairs(model.cfg, load_split(args.split), max(1, args.n))
            batches = [subset(pairs, slice(i, i + 8)) for i in range(0, len(pairs.yaw0), 8)]
    except CvloopError as exc:
        print(f"error: {exc}")
        return 2
    if not args.split:
        # The first four training worlds (test1's list), those the shipped checkpoints were trained on.
        gen = PairGenerator(model.cfg, list(SPLIT_WORLDS["test1"]), seed=args.seed, run=8)
        batches = [gen.batch(8) for _ in range(max(1, args.n // 8))]
    res = diagnose(model, [(b.ground, b.sat, b.K, b.yaw0, b.target) for b in batches], args.seed, args.shifts)
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
