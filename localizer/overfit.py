"""The overfit check: can the seed model, as configured, learn a small fixed set of training pairs?

``cvloop train --config C --overfit N [--minutes M] --out DIR``

``N`` pairs are drawn once (as training draws them: the config's worlds and capture times, +-20 m,
+-10 deg priors; seed ``TrainConfig.seed``), then the model trains on batches of those pairs only, for at
most ``M`` minutes. Every ``eval_every`` steps the same pairs are localised with the paper's pipeline
(the pose optimizer's last heading, the correlation's translation; no rotation search) and the shares
within 1 deg / 1 m are printed and appended to ``overfit.csv``; ``overfit.json`` holds the last
evaluation. It stops early once heading and lateral are both within the target on ``target_share`` of
the pairs. A pipeline that cannot fit 64 pairs cannot learn from thousands: a sign, a frame, a detached
tensor, a cap or a feature that carries no heading shows here in minutes, before a long run.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch

import frames
from localizer.data import Batch, PairGenerator
from localizer.model import SeedModel, torch_device
from localizer.projection import camera_matrices

COLUMNS = ("step", "wall_s", "loss", "heading_within_1deg", "lateral_within_1m", "longitudinal_within_1m",
           "heading_median_deg", "lateral_median_m", "longitudinal_median_m", "prior_heading_within_1deg")


def fixed_pairs(cfg, n: int, shift_m: float = 20.0, rot_deg: float = 10.0) -> Batch:
    """``n`` training pairs of configuration ``cfg`` (a :class:`localizer.train.Config`), drawn once from
    its seed with priors within +-``shift_m`` and +-``rot_deg``; consecutive runs of 8 share a (world,
    capture time)."""
    tc = cfg.train
    gen = PairGenerator(cfg.model, list(tc.train_worlds), seed=tc.seed * 1000 + 17, shift_m=shift_m, rot_deg=rot_deg,
                        run=8, lateral_m=tc.truth_lateral_m, junction_share=tc.near_junction_share,
                        junction_m=tc.near_junction_m)
    return gen.batch(n)


def subset(b: Batch, idx) -> Batch:
    return Batch(b.ground[idx], b.sat[idx], b.K[idx], b.yaw0[idx], b.target[idx])


@torch.inference_mode()
def evaluate(model: SeedModel, pairs: Batch, R_cv, t_vc, chunk: int = 8) -> dict:
    """The paper's pipeline on ``pairs``: per-pair errors in the true vehicle frame, and their shares
    within 1 deg / 1 m and medians (the prior's heading share beside them, for reference)."""
    was = model.training
    model.eval()
    dev = next(model.parameters()).device
    lon, lat, head = [], [], []
    for i in range(0, len(pairs.yaw0), chunk):
        b = subset(pairs, slice(i, i + chunk))
        out = model(*(x.to(dev) for x in (b.ground, b.sat, b.K)), R_cv.to(dev), t_vc.to(dev), b.yaw0.to(dev))
        yaw_true = (b.yaw0 + torch.deg2rad(b.target[:, 0])).numpy()
        e = frames.pose_errors(out["t"].cpu().numpy(), out["yaw"].cpu().numpy(), b.target[:, 1:].numpy(), yaw_true)
        lon.append(e[0])
        lat.append(e[1])
        head.append(e[2])
    model.train(was)
    lon, lat, head = (np.abs(np.concatenate(x)) for x in (lon, lat, head))
    prior = np.abs(pairs.target[:, 0].numpy())
    pct = lambda x, lim: float(100.0 * np.mean(x < lim))  # noqa: E731
    return {"heading_within_1deg": pct(head, 1.0), "lateral_within_1m": pct(lat, 1.0),
            "longitudinal_within_1m": pct(lon, 1.0), "heading_median_deg": float(np.median(head)),
            "lateral_median_m": float(np.median(lat)), "longitudinal_median_m": float(np.median(lon)),
            "prior_heading_within_1deg": pct(prior, 1.0)}


def progress_line(r: dict) -> str:
    """One evaluation of :func:`overfit` (a row of ``overfit.csv``) as a line of its progress."""
    return (f"step {r['step']:5d} {r['wall_s'] / 60:5.1f} min  loss {r['loss']:8.4f}  heading<1deg "
            f"{r['heading_within_1deg']:5.1f} %  lateral<1m {r['lateral_within_1m']:5.1f} %  "
            f"longitudinal<1m {r['longitudinal_within_1m']:5.1f} %  (medians {r['heading_median_deg']:.2f} deg, "
            f"{r['lateral_median_m']:.2f} m, {r['longitudinal_median_m']:.2f} m)")


def overfit(cfg, n: int, out: Path, minutes: float = 30.0, eval_every: int = 50, target_share: float = 95.0,
            progress: bool = True, shift_m: float = 20.0, rot_deg: float = 10.0, device: str | None = None) -> dict:
    """Train ``cfg`` on ``n`` fixed pairs (priors within +-``shift_m``, +-``rot_deg``: the paper's by default;
    ``shift_m = 0`` isolates the heading) for at most ``minutes`` on ``device`` (a ``torch_device`` name);
    returns the last evaluation (with ``step``, ``wall_s`` and ``reached``: heading < 1 deg and lateral < 1 m on
    ``target_share`` % or more)."""
    from localizer.train import learning_rate, recipe_step, trainable

    tc = cfg.train
    torch.manual_seed(tc.seed)
    torch.set_num_threads(tc.threads)
    out.mkdir(parents=True, exist_ok=True)
    t_draw = time.perf_counter()
    pairs = fixed_pairs(cfg, n, shift_m, rot_deg)
    draw_s = time.perf_counter() - t_draw
    dev = torch_device(device)
    model, kendall, optim = trainable(cfg, dev)
    R_cv, t_vc = camera_matrices(frames.CameraMount(), device=dev)
    check = {"n": n, "minutes": minutes, "shift_m": shift_m, "rot_deg": rot_deg}
    (out / "config.json").write_text(json.dumps({**cfg.to_dict(), "overfit": check}, indent=2))
    log = out / "overfit.csv"
    log.write_text(",".join(COLUMNS) + "\n")
    g = torch.Generator().manual_seed(tc.seed)
    steps_planned = max(1, tc.steps)
    step, loss, t0 = 0, float("nan"), time.perf_counter()

    def record() -> dict:
        r = {"step": step, "wall_s": time.perf_counter() - t0, "loss": loss, **evaluate(model, pairs, R_cv, t_vc)}
        with log.open("a") as fh:
            fh.write(",".join(f"{r[k]:.6g}" for k in COLUMNS) + "\n")
        if progress:
            print(progress_line(r), flush=True)
        return r

    row = record()
    while time.perf_counter() - t0 < minutes * 60.0:
        idx = torch.randperm(n, generator=g)[:tc.batch]
        for pg in optim.param_groups:
            pg["lr"] = learning_rate(tc, min(step, steps_planned - 1)) * pg.get("scale", 1.0)
        b = subset(pairs, idx).to(dev)
        lt = recipe_step(model, kendall, optim, b, R_cv, t_vc, tc, g, g)[0]  # both terms drawn from g, in turn
        loss = float(lt.detach())
        if not math.isfinite(loss):
            break
        step += 1
        if step % eval_every == 0:
            row = record()
            if row["heading_within_1deg"] >= target_share and row["lateral_within_1m"] >= target_share:
                break
    if step % eval_every:
        row = record()
    row = {**row, "n": n, "pair_draw_s": draw_s, "target_share": target_share,
           "reached": row["heading_within_1deg"] >= target_share and row["lateral_within_1m"] >= target_share}
    (out / "overfit.json").write_text(json.dumps(row, indent=2))
    torch.save({"model": model.state_dict(), "config": cfg.to_dict()}, out / "overfit_model.pt")
    return row
