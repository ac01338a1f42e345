"""Where generated files go: ``$CVLOOP_CACHE`` or ``cache/`` at the repository root (git-ignored)."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent


def cache_dir(*parts: str) -> Path:
    """A folder under the cache root, created on demand."""
    root = Path(os.environ.get("CVLOOP_CACHE", REPO_ROOT / "cache"))
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path


def private_tmp(out: Path) -> Path:
    """A temporary name beside ``out`` that no other process uses (keeping its suffixes, which tools
    read as the format): a cache entry is built there and moved onto ``out`` with ``os.replace``
    (atomic), so that worker processes building the same entry at once neither read a half-written
    file nor move each other's away."""
    return out.with_name(f".tmp-{os.getpid()}-{out.name}")


def sumo_home() -> Path:
    """SUMO_HOME of the eclipse-sumo wheel (binaries and tools; libsumo's own points elsewhere)."""
    import sumo

    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str) -> str:
    return str(sumo_home() / "bin" / name)


def sumo_tool_env() -> dict:
    """Environment for running SUMO's command-line tools (SUMO_HOME set, so no XML warning)."""
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    return env
