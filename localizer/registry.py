"""Localizers by name: ``make_localizer("classical")``, a checkpoint, a map product, or anyone's plugin.

A name is one of:

* a built-in: ``odometry``, ``oracle``, ``classical``, ``lm``, ``seed``, ``seed-gp``, ``seed-nounc``;
* a seed checkpoint path (``.pt``);
* a seed name or path with serving fields after a ``?`` (``seed?serve_passes=2``,
  ``model.pt?heading_within_prior=false&optimizer_levels=8/4``: :data:`localizer.checkpoint.SERVING_FIELDS`, read
  as an export's ``--set``), the weights as they are, served so;
* ``module.path:factory`` — a callable in an importable module (on ``sys.path``) that returns a localizer;
* the name of an installed entry point of the group ``crossview_loop.localizers`` (its value is such a
  ``module:factory``);
* two or more names joined by ``+`` (their maps multiplied, :class:`localizer.combined.MapProduct`).

A plugin or entry point may take keyword arguments after a ``?``: ``pkg.mod:make?threshold=0.3&mode=fast``
(values are read as int, float, true / false, or else kept as text). The factory's result must have a
``localize(query)`` method; its ``name`` labels the results (the spec itself where it has none). Worker
processes and Ray tasks receive the name and build the localizer themselves, so a plugin works wherever a
built-in does, provided its module is importable there.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from pathlib import Path
from urllib.parse import parse_qsl

from errors import CvloopError
from localizer.base import Localizer, OdometryOnly, Oracle

NAMES = ("odometry", "oracle", "classical")  # the baselines; "seed", "seed-gp", "seed-nounc" or a .pt path load a model
MODELS = ("seed", "seed-gp", "seed-nounc", "lm")
ENTRY_POINT_GROUP = "crossview_loop.localizers"
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
# The shipped checkpoint of each seed name. seed: the paper's pipeline without a rotation search (tiles turned to
# the prior's heading, the pose optimizer started at the read-out), the 12000-step recipe through ten warm-restart
# cycles, the last three with half their priors near the true heading, the last two with random worlds of one-way
# roads beside the train split's and the last also with worlds of roads of three and four lanes
# (localizer/configs/seed-prior-readout-basin-coarse-12000*.toml). seed-gp / seed-nounc: the ablations fine-tuned
# from the base run seed-cpu.pt, as seed-cpu-rot.pt (the default seed before) was; not trained alike with seed.
# Every checkpoint and its figures: docs/checkpoints.md.
SHIPPED = {"seed": "seed-prior-readout-basin-coarse-12000-restart12-near-lanes.pt", "seed-gp": "seed-gp-cpu.pt",
           "seed-nounc": "seed-nounc-cpu.pt"}
LM_CHECKPOINT = "seed-cpu-rot.pt"  # whose backbones ``lm`` reads (localizer.lm), the figures' of docs/findings.md


def make_localizer(name: str, seed: int = 0) -> Localizer:
    """The localizer ``name`` (see the module doc); ``seed`` seeds the oracle's noise. ``A+B`` multiplies
    its members' maps, each smoothed by its ``map_smoothing_m`` (default 0.5 m)."""
    if "+" in name:
        from localizer.combined import MapProduct

        members = [make_localizer(part.strip(), seed) for part in name.split("+")]
        return MapProduct(members, [float(getattr(m, "map_smoothing_m", 0.5)) for m in members])
    if name == "odometry":
        return OdometryOnly()
    if name == "oracle":
        return Oracle(seed=seed)
    if name == "classical":
        from localizer.classical import ClassicalMatcher

        return ClassicalMatcher()
    if name == "lm":
        from localizer.lm import make_lm

        return make_lm()
    if is_seed_spec(name):
        from localizer.seed import make_seed

        return make_seed(name)
    base, _, args = name.partition("?")
    if ":" in base:
        return _build(name, _import(name, base), args)
    plugin = _entry_points().get(base)
    if plugin is not None:
        return _build(name, _load_entry_point(name, plugin), args)
    raise CvloopError(f"unknown localizer {name!r}; known: {list(NAMES) + list(MODELS)}, a checkpoint path (.pt), "
                      f"module.path:factory, an installed plugin ({sorted(_entry_points()) or 'none installed'}), "
                      "or two or more joined by '+' (seed+classical)")


def is_checkpoint_path(name: str) -> bool:
    """Whether the localizer name ``name`` is a seed checkpoint's path, with or without serving fields: its part
    before any ``?`` ends in ``.pt`` (``pkg.mod:make?ckpt=model.pt`` is a plugin's, its argument a path of its
    own)."""
    return name.partition("?")[0].endswith(".pt")


def is_seed_spec(name: str) -> bool:
    """Whether ``name`` is a seed model's: a shipped seed name or a checkpoint path, each with or without serving
    fields after a ``?``."""
    return name.partition("?")[0] in SHIPPED or is_checkpoint_path(name)


def seed_file(name: str, must_exist: bool = True) -> Path:
    """The checkpoint file of the seed spec ``name`` (:func:`is_seed_spec`): a shipped name's
    (:func:`shipped_checkpoint`, an error if it is missing and ``must_exist``) or the path's."""
    base = name.partition("?")[0]
    if base not in SHIPPED:
        return Path(base)
    return shipped_checkpoint(base) if must_exist else CHECKPOINT_DIR / SHIPPED[base]


def shipped_checkpoint(name: str) -> Path:
    """The shipped checkpoint file of the seed name ``name`` (a key of :data:`SHIPPED`); an error naming the
    missing file if it is not there."""
    path = CHECKPOINT_DIR / SHIPPED[name]
    if not path.is_file():
        raise CvloopError(f"no shipped checkpoint for {name!r} yet (localizer/checkpoints/{path.name} is "
                          "missing): train one with `cvloop train` and pass it with --checkpoint")
    return path


def lm_checkpoint() -> Path:
    """The checkpoint whose backbones ``lm`` reads (:data:`LM_CHECKPOINT`); an error naming it if it is missing."""
    path = CHECKPOINT_DIR / LM_CHECKPOINT
    if not path.is_file():
        raise CvloopError(f"no shipped checkpoint for 'lm' (localizer/checkpoints/{path.name}, whose features it "
                          "reads, is missing)")
    return path


def check_localizer(name: str) -> None:
    """Raise what :func:`make_localizer` would for ``name``, without loading a model (for a command to fail at
    once on a bad name before its work, which builds each localizer where it runs): a seed name's shipped
    checkpoint or a ``.pt`` path must be a file (and its serving fields, if any, valid for it), a baseline or a
    plugin is built and dropped."""
    if "+" in name:
        for part in name.split("+"):
            check_localizer(part.strip())
        return
    if name == "lm":
        lm_checkpoint()
    elif is_seed_spec(name):
        path = seed_file(name)
        if not path.is_file():
            raise CvloopError(f"checkpoint not found: {path}")
        if "?" in name:  # the serving fields' names and values, checked against the checkpoint's configuration
            from localizer.checkpoint import load_checkpoint, seed_config, serving_args, with_serving

            serving = serving_args(name, name.partition("?")[2])
            try:
                seed_config(with_serving(load_checkpoint(path)["config"]["model"], serving, f"localizer {name!r}"))
            except CvloopError as exc:
                raise CvloopError(f"localizer {name!r}: {exc}") from None
    else:
        make_localizer(name)


def checkpoint_files(name: str) -> list:
    """The model files the localizer ``name`` loads (Paths; none for a plugin or a baseline): a seed name's
    shipped checkpoint, ``lm``'s (whose features it reads, :data:`LM_CHECKPOINT`), a ``.pt`` path,
    each member's for ``A+B``."""
    if "+" in name:
        return [p for part in name.split("+") for p in checkpoint_files(part.strip())]
    if name == "lm":
        path = CHECKPOINT_DIR / LM_CHECKPOINT
    elif is_seed_spec(name):
        path = seed_file(name, must_exist=False)
    else:
        path = None
    return [path] if path is not None and path.is_file() else []


def _entry_points() -> dict:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _import(spec: str, target: str):
    module_name, _, attr = target.partition(":")
    if not module_name or not attr:
        raise CvloopError(f"localizer {spec!r}: a plugin is module.path:factory")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import failure of someone else's module is a user error here
        raise CvloopError(f"localizer {spec!r}: cannot import {module_name!r} ({type(exc).__name__}: {exc})") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise CvloopError(f"localizer {spec!r}: module {module_name!r} has no {attr!r}")
        obj = getattr(obj, part)
    return obj


def _load_entry_point(spec: str, ep):
    try:
        return ep.load()
    except Exception as exc:
        raise CvloopError(f"localizer {spec!r}: its entry point {ep.value!r} does not load "
                          f"({type(exc).__name__}: {exc})") from None


def _value(text: str):
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def plugin_kwargs(spec: str, args: str) -> dict:
    """The keyword arguments of a plugin spec's ``?k=v&k2=v2`` part."""
    pairs = parse_qsl(args, keep_blank_values=True, strict_parsing=False) if args else []
    if args and not pairs:
        raise CvloopError(f"localizer {spec!r}: arguments are ?key=value&key=value")
    return {k: _value(v) for k, v in pairs}


def _build(spec: str, factory, args: str):
    if not callable(factory):
        raise CvloopError(f"localizer {spec!r}: {factory!r} is not callable")
    kwargs = plugin_kwargs(spec, args)
    try:
        loc = factory(**kwargs)
    except Exception as exc:
        raise CvloopError(f"localizer {spec!r}: the factory raised {type(exc).__name__}: {exc}") from None
    if not callable(getattr(loc, "localize", None)):
        raise CvloopError(f"localizer {spec!r}: the factory returned {type(loc).__name__}, "
                          "which has no localize(query)")
    if not isinstance(getattr(loc, "name", None), str):
        try:
            loc.name = spec
        except AttributeError:
            raise CvloopError(f"localizer {spec!r}: its result has no name and takes none") from None
    return loc
