"""Localizer names, checkpoints and their errors (localizer.registry)."""

import pytest

from errors import CvloopError
from localizer.registry import make_localizer


def test_registry():
    assert make_localizer("classical").name == "classical"
    with pytest.raises(CvloopError, match="unknown localizer"):
        make_localizer("telepathy")


def test_a_seed_is_named_as_it_was_asked_for():
    """A shipped name keeps its name; a checkpoint path is named by that path, in a map product as well (a run's
    summary.json labels it so), not as the shipped seed it is not."""
    from localizer.registry import CHECKPOINT_DIR

    path = str(CHECKPOINT_DIR / "seed-prior.pt")
    assert make_localizer("seed").name == "seed"
    assert make_localizer(path).name == path
    assert make_localizer(f"{path}+classical").name == f"{path}+classical"


def test_a_name_is_checked_without_loading_a_model(tmp_path, monkeypatch):
    """check_localizer fails as make_localizer would on a bad name or a missing file, and loads no model."""
    import subprocess
    import sys

    import localizer.registry as reg
    from localizer.registry import check_localizer

    code = ("import sys; from localizer.registry import check_localizer; check_localizer('seed+classical'); "
            "check_localizer('lm'); print('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() \
        == "False"
    with pytest.raises(CvloopError, match="unknown localizer"):
        check_localizer("classical+telepathy")
    with pytest.raises(CvloopError, match="checkpoint not found"):
        check_localizer(str(tmp_path / "none.pt"))
    monkeypatch.setattr(reg, "CHECKPOINT_DIR", tmp_path)
    for name in ("seed-gp", "lm"):
        with pytest.raises(CvloopError, match="no shipped checkpoint"):
            check_localizer(name)
        with pytest.raises(CvloopError, match="no shipped checkpoint"):
            make_localizer(name)
