"""Where a result came from: the block every output JSON carries (``provenance``) and its schema version.

``provenance(...)`` = {``schema``, ``package`` (name and version), ``git`` (commit and whether the work tree
had uncommitted changes, where the package runs from a git checkout), ``python``, ``torch`` (the installed
version, read without importing it), ``checkpoints`` (each model file a localizer loads, with its sha256),
and what the caller adds: the resolved scenario (every field), the route (its edges), the seeds}. A reader
compares two results by it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import math
import platform
import subprocess
from pathlib import Path

SCHEMA_VERSION = 2  # of summary.json, metrics.json, speed.json, drift.json: 2 added provenance, APE / RPE
ROOT = Path(__file__).resolve().parent.parent


@functools.lru_cache(maxsize=None)
def _git() -> dict | None:
    if not (ROOT / ".git").exists():
        return None
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": dirty}


@functools.lru_cache(maxsize=64)
def _sha256(path: str, mtime_ns: int, size: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sha256(path: Path) -> str:
    """The file's sha256 (cached per path, modification time and size)."""
    st = Path(path).stat()
    return _sha256(str(path), st.st_mtime_ns, st.st_size)


def checkpoints(localizer_names) -> dict:
    """{name: {path (relative to the repository where it lies in it), sha256}} of every checkpoint the named
    localizers load (:func:`localizer.registry.checkpoint_files`)."""
    from localizer.registry import checkpoint_files

    out = {}
    for name in localizer_names:
        for p in checkpoint_files(name):
            try:
                shown = p.resolve().relative_to(ROOT).as_posix()
            except ValueError:
                shown = str(p)
            out[shown] = sha256(p)
    return out


def localizer_id(name: str) -> str:
    """What a stored result was computed with: the localizer's name, and for a model (seed, its ablations,
    lm on the seed's features, a .pt path) each checkpoint's content hash (a retrained checkpoint does not
    give the result on disk); a map product ``A+B`` as its members' ids."""
    from localizer.registry import checkpoint_files

    if "+" in name:
        return "+".join(localizer_id(part) for part in name.split("+"))
    files = checkpoint_files(name)
    return name if not files else f"{name}@" + "+".join(sha256(p)[:12] for p in files)


def provenance(localizers=(), scenario=None, **extra) -> dict:
    """The provenance block (see the module doc); ``scenario`` a Scenario (all its fields are written),
    ``extra`` anything else the caller states (route, seeds, split, world)."""
    try:
        version = importlib.metadata.version("crossview-loop")
    except importlib.metadata.PackageNotFoundError:
        version = None
    block = {"schema": SCHEMA_VERSION, "package": {"name": "crossview-loop", "version": version}, "git": _git(),
             "python": platform.python_version(), "platform": platform.platform(),
             "checkpoints": checkpoints(localizers)}
    try:
        block["torch"] = importlib.metadata.version("torch")
    except importlib.metadata.PackageNotFoundError:
        pass
    if scenario is not None:
        block["scenario"] = dataclasses.asdict(scenario)
    return {**block, **extra}


def strict(obj):
    """``obj`` with every non-finite float (NaN, inf) replaced by None, so that it is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    return obj


def write_json(path: Path, obj: dict, indent: int = 2) -> None:
    """Write ``obj`` as strict JSON (non-finite numbers as null), atomically (a temporary file renamed)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(strict(obj), indent=indent, allow_nan=False))
    tmp.replace(path)
