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


def test_serving_fields_in_a_name_serve_the_same_weights_so():
    """``NAME?FIELD=VALUE``: the shipped seed's or a path's weights, its configuration with those serving fields
    changed (the same model as an export with ``--set`` of them), named as asked; the result's folder in
    ``cvloop eval`` names the fields."""
    import dataclasses

    import torch

    from benchmarks.eval import _folder
    from localizer.checkpoint import model_from_checkpoint
    from localizer.registry import CHECKPOINT_DIR, SHIPPED, check_localizer, checkpoint_files

    shipped = model_from_checkpoint(CHECKPOINT_DIR / SHIPPED["seed"])
    loc = make_localizer("seed?serve_passes=2&optimizer_levels=8/4")
    assert loc.name == "seed?serve_passes=2&optimizer_levels=8/4"
    assert loc.model.cfg == dataclasses.replace(shipped.cfg, serve_passes=2, optimizer_levels=(8, 4))
    assert all(torch.equal(v, shipped.state_dict()[k]) for k, v in loc.model.state_dict().items())
    assert checkpoint_files("seed?serve_passes=2") == checkpoint_files("seed")
    stage = CHECKPOINT_DIR / "seed-prior-readout-basin-coarse-12000-restart5"
    assert make_localizer(f"{stage}.pt?serve_passes=2").model.cfg == model_from_checkpoint(f"{stage}-2pass.pt").cfg
    check_localizer(f"{stage}.pt?serve_passes=2+classical")
    assert _folder(f"{stage}.pt?serve_passes=2") == f"checkpoint-{stage.name}-serve_passes_2"
    assert _folder("seed?serve_passes=2+classical") == "seed-serve_passes_2+classical"


@pytest.mark.parametrize("spec, error", [
    ("seed?width=32", r"\['width'\] cannot change at serving"),
    ("seed?serve_passes=two", "serve_passes='two' is not a value"),
    ("seed?serve_passes=0", r"'seed\?serve_passes=0'.*serve_passes 0"),
    ("seed-gp?heading_within_prior=maybe", "is not a value"),
])
def test_a_bad_serving_field_in_a_name_is_an_error_naming_it(spec, error):
    """A field that is not a serving one, or a value not of its type or out of its range: check_localizer (before a
    command's work) and make_localizer fail alike, naming the spec."""
    from localizer.registry import check_localizer

    with pytest.raises(CvloopError, match=error):
        check_localizer(spec)
    with pytest.raises(CvloopError, match=spec.split("?")[1].split("=")[0]):
        make_localizer(spec)
