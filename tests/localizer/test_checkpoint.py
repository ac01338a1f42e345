"""Checkpoint files (localizer.checkpoint): a save loads back strictly into the same model, an export drops
the optimiser and keeps no machine path, and bad files are clear errors."""

import dataclasses
from pathlib import Path

import pytest
import torch

from errors import CvloopError
from localizer.checkpoint import export_checkpoint, load_checkpoint, model_from_checkpoint, save_checkpoint
from localizer.losses import KendallWeights
from localizer.model import CPU, SeedModel
from localizer.train import Config, TrainConfig

ROOT = Path(__file__).resolve().parents[2]


def _tiny_model():
    cfg = dataclasses.replace(CPU, ground_hw=(32, 128), sat_px=128, sat_m_per_px=0.8, width=4, heads=2,
                              optimizer_dim=8, window=4, search_m=16.0)
    torch.manual_seed(0)
    return cfg, SeedModel(cfg)


def test_a_saved_checkpoint_loads_back_strictly_and_an_export_is_smaller_and_has_no_machine_path(tmp_path):
    cfg, model = _tiny_model()
    kendall = KendallWeights()
    optim = torch.optim.Adam(list(model.parameters()) + list(kendall.parameters()), lr=1e-3)
    loss = sum(p.sum() for p in model.parameters())
    loss.backward()
    optim.step()  # an optimiser with state, as a training checkpoint has
    init = ROOT / "localizer" / "checkpoints" / "seed-cpu.pt"
    run = Config(model=cfg, train=TrainConfig(init_from=str(init)))
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, model, kendall, optim, 7, run, {"draws": 3})
    back = model_from_checkpoint(path)
    assert back.cfg == cfg
    for (k, v), (k2, v2) in zip(model.state_dict().items(), back.state_dict().items()):
        assert k == k2 and torch.equal(v, v2)
    ckpt = load_checkpoint(path)
    assert ckpt["step"] == 7 and ckpt["data"] == {"draws": 3} and "optim" in ckpt
    shipped = export_checkpoint(path, tmp_path / "ship.pt", {"yaw_search_deg": 4.0, "optimizer_levels": (8, 2),
                                                             "heading_within_prior": True, "iterations": 3})
    exported = load_checkpoint(shipped)
    assert "optim" not in exported and shipped.stat().st_size < path.stat().st_size
    assert exported["config"]["train"]["init_from"] == "localizer/checkpoints/seed-cpu.pt"
    assert exported["config"]["model"]["yaw_search_deg"] == 4.0
    assert model_from_checkpoint(shipped).cfg.optimizer_levels == (8, 2)
    assert model_from_checkpoint(shipped).cfg.heading_within_prior
    assert not model_from_checkpoint(path).cfg.heading_within_prior
    assert model_from_checkpoint(shipped).cfg.yaw_search_deg == 4.0
    assert model_from_checkpoint(shipped).cfg.iterations == 3  # the rounds change no weight: it loads strictly
    with pytest.raises(CvloopError, match="only the serving fields"):
        export_checkpoint(path, tmp_path / "bad.pt", {"width": 8})


def test_bad_checkpoints_are_clear_errors(tmp_path):
    with pytest.raises(CvloopError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CvloopError, match="bad.pt is not readable"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(CvloopError, match="not a crossview-loop seed checkpoint"):
        load_checkpoint(other)
