"""Where generated files go and SUMO's tools (sim.paths)."""

import os
from pathlib import Path

from sim.paths import cache_dir, private_tmp, sumo_binary, sumo_tool_env


def test_the_cache_root_follows_the_environment_and_folders_are_made(tmp_path, monkeypatch):
    monkeypatch.setenv("CVLOOP_CACHE", str(tmp_path / "c"))
    d = cache_dir("networks", "x")
    assert d == tmp_path / "c" / "networks" / "x" and d.is_dir()
    monkeypatch.delenv("CVLOOP_CACHE")
    assert cache_dir().parent == Path(__file__).resolve().parents[2]  # cache/ at the repository root
    assert cache_dir().name == "cache"


def test_a_private_temporary_name_is_beside_the_target_keeps_its_suffixes_and_names_the_process():
    out = Path("/some/dir/net.net.xml.gz")
    tmp = private_tmp(out)
    assert tmp.parent == out.parent and tmp.name.endswith(".net.xml.gz") and str(os.getpid()) in tmp.name
    assert tmp != out


def test_sumo_s_binaries_and_tool_environment_come_from_the_wheel():
    netconvert = Path(sumo_binary("netconvert"))
    assert netconvert.is_file() and os.access(netconvert, os.X_OK)
    env = sumo_tool_env()
    assert Path(env["SUMO_HOME"]) == netconvert.parent.parent and env["PATH"] == os.environ["PATH"]
