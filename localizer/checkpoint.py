"""Seed checkpoints on disk: the one format (``FORMAT``), written atomically, read with ``weights_only=True``;
``python -m localizer.checkpoint SRC DST [--set FIELD=VALUE]`` exports one to ship.

A checkpoint is a dict: ``model`` (state dict), ``config`` ({"model": SeedConfig fields, "train": TrainConfig
fields}), ``step``, and for resuming ``kendall``, ``optim`` and ``data`` (the pair generator's state); a shipped
one (:func:`export_checkpoint`) has no optimiser state. Serving (``localizer.seed``, ``localizer.lm``) reads
checkpoints through this module alone, not through training.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from errors import CvloopError
from localizer.model import SeedConfig, SeedModel

FORMAT = "crossview-loop seed v1"
# The SeedConfig fields that change how a trained model is served and not its weights: an export may set them
# (``--set``), and a localizer name may (``PATH.pt?serve_passes=2``, ``seed?heading_within_prior=false``).
SERVING_FIELDS = frozenset({"yaw_search_deg", "yaw_search_step_deg", "yaw_search_level", "optimizer_levels",
                            "heading_within_prior", "heading_kept_within_deg", "iterations", "round_readout",
                            "serve_passes"})


def seed_config(fields: dict) -> SeedConfig:
    """A SeedConfig from a checkpoint's stored fields (lists back to tuples); validates them."""
    return SeedConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


def save_checkpoint(path: Path, model, kendall, optim, step: int, cfg, data_state: dict | None = None) -> None:
    """A training checkpoint (``cfg``: a :class:`localizer.train.Config`), written to a temporary file and
    renamed, so that a kill mid-write leaves the previous one."""
    tmp = path.with_suffix(".tmp")
    torch.save(
        {
            "model": model.state_dict(),
            "kendall": kendall.state_dict(),
            "optim": optim.state_dict(),
            "step": step,
            "config": cfg.to_dict(),
            "data": data_state,
            "format": FORMAT,
        },
        tmp,
    )
    tmp.replace(path)


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint with ``weights_only=True``; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise CvloopError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a damaged file
        raise CvloopError(f"checkpoint {path} is not readable ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CvloopError(f"checkpoint {path} is not a crossview-loop seed checkpoint")
    return ckpt


def model_from_checkpoint(path: str | Path, serving: dict | None = None) -> SeedModel:
    """A SeedModel with the checkpoint's configuration and weights, loaded strictly; ``serving`` ({field: value},
    fields of :data:`SERVING_FIELDS` alone) changes how it is served."""
    ckpt = load_checkpoint(path)
    cfg = seed_config(with_serving(ckpt["config"]["model"], serving or {}, f"checkpoint {path}"))
    model = SeedModel(cfg)
    try:
        model.load_state_dict(ckpt["model"], strict=True)
    except RuntimeError as exc:
        raise CvloopError(f"checkpoint {path} does not match the model: {str(exc).splitlines()[0]}") from None
    return model.eval()


def export_checkpoint(src: str | Path, dst: str | Path, model_set: dict | None = None) -> Path:
    """A checkpoint to ship: ``src`` without its optimiser state (a third of the size; it cannot be
    ``--resume``d, only loaded), with ``init_from`` made relative to the repository root when it points
    into the repository (no path of the training machine goes into a commit). ``model_set`` changes
    fields of the model configuration that do not touch the weights (the serving ones, e.g.
    ``yaw_search_deg``); the result must still load strictly."""
    ckpt = load_checkpoint(src)
    ckpt.pop("optim", None)
    if model_set:
        model_cfg = with_serving(ckpt["config"]["model"], model_set, "--set")
        seed_config(model_cfg)  # validates
        ckpt["config"]["model"] = model_cfg
    init = ckpt["config"]["train"].get("init_from")
    if init:
        root = Path(__file__).resolve().parent.parent
        try:
            ckpt["config"]["train"]["init_from"] = Path(init).resolve().relative_to(root).as_posix()
        except ValueError:
            ckpt["config"]["train"]["init_from"] = Path(init).name
    dst = Path(dst)
    torch.save(ckpt, dst)
    return dst


def with_serving(fields: dict, serving: dict, what: str) -> dict:
    """A checkpoint's stored model fields with the serving fields ``serving`` changed; an error naming ``what``
    (the export's ``--set``, a localizer's name) for a field that is not a serving one."""
    _serving_only(serving, what)
    return {**fields, **serving}


def _serving_only(names, what: str) -> None:
    bad = sorted(set(names) - SERVING_FIELDS)
    if bad:
        raise CvloopError(f"{what}: {bad} cannot change at serving (only the serving fields "
                          f"{sorted(SERVING_FIELDS)} can)")


def serving_args(spec: str, args: str) -> dict:
    """The serving fields of a seed localizer's name, ``NAME?FIELD=VALUE&FIELD=VALUE`` (``args`` the part after
    the ``?``), each read as :func:`set_value` reads an export's ``--set``, a tuple's items separated by ``/`` as
    well as by ``,`` (``optimizer_levels=8/4``: the commands' lists of names are comma-separated); an error naming
    ``spec`` for a field that is not a serving one or a value that is not of its type."""
    from urllib.parse import parse_qsl

    pairs = parse_qsl(args, keep_blank_values=True)
    if args and not pairs:
        raise CvloopError(f"localizer {spec!r}: serving fields are ?FIELD=VALUE&FIELD=VALUE")
    _serving_only([k for k, _ in pairs], f"localizer {spec!r}")
    out = {}
    for k, v in pairs:
        try:
            out[k] = set_value(k, v.replace("/", ","))
        except (ValueError, KeyError):
            raise CvloopError(f"localizer {spec!r}: {k}={v!r} is not a value of that field") from None
    return out


def set_value(field: str, text: str):
    """The value of an export's ``--set FIELD=TEXT``, of the type of that SeedConfig field's default: true / false
    for a flag, comma-separated integers for a tuple (``optimizer_levels=8,4``), else an int or a float (a name
    that is no field is read as a float; :func:`export_checkpoint` refuses it)."""
    default = {f.name: f.default for f in dataclasses.fields(SeedConfig)}.get(field, 0.0)
    if isinstance(default, bool):
        return {"true": True, "false": False}[text.lower()]
    if isinstance(default, tuple):
        return tuple(int(x) for x in text.split(","))
    return type(default)(text)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="python -m localizer.checkpoint", description="export a checkpoint to ship")
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a serving field of the model configuration, e.g. yaw_search_deg=5, optimizer_levels=8,4, "
        "iterations=3 (the optimizer's rounds; its weights are per level) or heading_within_prior=true (repeatable)",
    )
    a = ap.parse_args()
    sets = {}
    for kv in a.set:
        k, _, v = kv.partition("=")
        try:
            sets[k] = set_value(k, v)
        except (ValueError, KeyError):
            ap.error(f"--set {kv}: FIELD=NUMBER (optimizer_levels: LEVEL,LEVEL,...; heading_within_prior: true|false)")
    try:
        print(f"wrote {export_checkpoint(a.src, a.dst, sets)}")
    except CvloopError as exc:
        raise SystemExit(f"python -m localizer.checkpoint: {exc}") from None
