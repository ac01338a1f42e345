"""Training: a tiny configuration trains, checkpoints, resumes to the same weights; DDP on gloo."""

import os
import socket
from pathlib import Path

import pytest
import torch

from benchmarks.cli import main
from errors import CvloopError
from localizer.checkpoint import load_checkpoint, model_from_checkpoint
from localizer.query_splits import SPLIT_WORLDS
from tests.worlds import SMALL

TINY = """
[model]
ground_hw = [32, 128]
sat_px = 128
sat_m_per_px = 0.8
width = 4
heads = 2
optimizer_dim = 8
window = 4
search_m = 16.0

[train]
steps = STEPS
batch = 2
checkpoint_every = 2
log_every = 1
threads = 1
run = 4
worlds = ["SMALL"]
""".replace("SMALL", SMALL)



def tiny_config():
    """A seed configuration small enough to train a few steps in a test (the CPU one, scaled down)."""
    import dataclasses

    from localizer.model import CPU

    return dataclasses.replace(CPU, ground_hw=(32, 128), sat_px=128, sat_m_per_px=0.8, width=4, heads=2,
                               optimizer_dim=8, window=4, search_m=16.0)

def _config(tmp_path, steps):
    p = tmp_path / f"tiny{steps}.toml"
    p.write_text(TINY.replace("STEPS", str(steps)))
    return str(p)


def test_train_checkpoint_and_resume_match_an_uninterrupted_run(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["train", "--config", _config(tmp_path, 4), "--out", str(straight), "--quiet"]) == 0
    assert main(["train", "--config", _config(tmp_path, 4), "--out", str(split), "--until", "2", "--quiet"]) == 0
    assert load_checkpoint(split / "checkpoint.pt")["step"] == 2
    assert main(["train", "--config", _config(tmp_path, 4), "--out", str(split), "--resume", "--quiet"]) == 0
    a, b = load_checkpoint(straight / "checkpoint.pt"), load_checkpoint(split / "checkpoint.pt")
    assert a["step"] == b["step"] == 4
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    log = (straight / "train_log.csv").read_text().splitlines()
    assert log[0].startswith("step,loss,pose_l1,triplet,triplet_8,triplet_4,triplet_2,") and len(log) == 5
    assert (straight / "config.json").exists()
    model = model_from_checkpoint(straight / "checkpoint.pt")
    assert model.cfg.width == 4


@pytest.mark.skipif(torch.cuda.is_available(), reason="the error of a machine without CUDA")
def test_training_on_a_device_that_is_not_there_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CVLOOP_DEVICE", "cpu")  # restored after the test: the command sets it for its processes
    assert main(["train", "--config", _config(tmp_path, 1), "--out", str(tmp_path / "x"), "--device", "cuda",
                 "--quiet"]) == 2
    assert "no such CUDA device here" in capsys.readouterr().err


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_training_on_cuda_checkpoints_weights_that_load_on_the_cpu_and_resume(tmp_path, monkeypatch):
    monkeypatch.setenv("CVLOOP_DEVICE", "cpu")
    out = tmp_path / "cuda"
    assert main(["train", "--config", _config(tmp_path, 2), "--out", str(out), "--until", "1", "--device", "cuda",
                 "--quiet"]) == 0
    assert main(["train", "--config", _config(tmp_path, 2), "--out", str(out), "--resume", "--device", "cuda",
                 "--quiet"]) == 0
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 2
    assert next(model_from_checkpoint(out / "checkpoint.pt").parameters()).device.type == "cpu"


def test_the_triplet_loss_reaches_the_coarse_features_only_when_their_level_is_supervised():
    """The read-out level's correlation gives the 1/8 features no gradient; supervising 1/8 does."""

    import frames
    from localizer.data import PairGenerator
    from localizer.losses import KendallWeights
    from localizer.model import SeedModel
    from localizer.projection import camera_matrices
    from localizer.train import optimise

    cfg = tiny_config()
    batch = PairGenerator(cfg, [SMALL], seed=0, run=4).batch(2)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    grads = {}
    for levels in ((2,), (8, 4, 2)):
        torch.manual_seed(0)
        model, kendall = SeedModel(cfg), KendallWeights(init_pose=50.0)  # exp(-50): the pose loss is off
        optim = torch.optim.SGD(list(model.parameters()) + list(kendall.parameters()), lr=0.0)
        _, _, lt, per_level = optimise(model, kendall, optim, batch, R_cv, t_vc, levels)
        assert set(per_level) == set(levels) and torch.isclose(lt, torch.stack(list(per_level.values())).mean())
        grads[levels] = float(model.sat_net.out[0].weight.grad.abs().sum())
    assert grads[(2,)] < 1e-12 < grads[(8, 4, 2)]


def test_rotation_negatives_resume_like_an_uninterrupted_run_and_are_logged(tmp_path):
    """The wrong headings are drawn from (seed, step, rank): a resumed run draws the same ones."""
    def config(steps):
        p = tmp_path / f"rot{steps}.toml"
        p.write_text(
            TINY.replace("STEPS", str(steps)).replace(
                "[train]", '[train]\nrotation_negatives = 2\ntriplet_at = "truth"'
            )
        )
        return str(p)

    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["train", "--config", config(3), "--out", str(straight), "--quiet"]) == 0
    assert main(["train", "--config", config(3), "--out", str(split), "--until", "2", "--quiet"]) == 0
    assert main(["train", "--config", config(3), "--out", str(split), "--resume", "--quiet"]) == 0
    a, b = load_checkpoint(straight / "checkpoint.pt"), load_checkpoint(split / "checkpoint.pt")
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    header, *rows = (straight / "train_log.csv").read_text().splitlines()
    col = header.split(",").index("triplet_rot")
    assert len(rows) == 3 and all(0.0 < float(r.split(",")[col]) < 20.0 for r in rows)


def test_the_rotation_term_compares_the_true_heading_with_wrong_ones_and_reaches_the_features():

    import frames
    from localizer.data import PairGenerator
    from localizer.losses import KendallWeights
    from localizer.model import SeedModel
    from localizer.projection import camera_matrices
    from localizer.train import optimise, rotation_probe

    cfg = tiny_config()
    batch = PairGenerator(cfg, [SMALL], seed=0, run=4).batch(2)
    yaws, t = rotation_probe(batch, 3, (2.0, 6.0), torch.Generator().manual_seed(0))
    true = batch.yaw0 + torch.deg2rad(batch.target[:, 0])
    off = torch.rad2deg(yaws[:, 1:] - true[:, None]).abs()
    assert yaws.shape == (2, 4) and torch.allclose(yaws[:, 0], true) and torch.equal(t, batch.target[:, 1:])
    assert bool(((off >= 2.0 - 1e-4) & (off <= 6.0 + 1e-4)).all())
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    torch.manual_seed(0)
    model, kendall = SeedModel(cfg), KendallWeights(init_pose=50.0)  # the pose loss is off
    # The probe's column 0 is the features' cosine at the true pose: the same synthesis as the model's own.
    with torch.no_grad():
        fg, (fs, _) = model.ground_net(batch.ground), model.sat_net(batch.sat)
        cos = model.aligned_cosine(fg, fs, batch.K, R_cv, t_vc, yaws, t)
        f, m = model.synthesize(fg, batch.K, R_cv, t_vc, true, t, upto=2)[2]
        ref = ((f * fs[2]).sum(1, keepdim=True) * m).sum((1, 2, 3)) / m.sum((1, 2, 3))
    assert torch.allclose(cos[2][:, 0], ref, atol=1e-5)
    optim = torch.optim.SGD(list(model.parameters()) + list(kendall.parameters()), lr=0.0)
    _, _, lt, per = optimise(model, kendall, optim, batch, R_cv, t_vc, (2,), "truth", (yaws, t))
    assert torch.isclose(lt, per[2] + per["rot"])
    want = torch.nn.functional.softplus(10.0 * (cos[2][:, 1:] - cos[2][:, :1])).mean()
    assert torch.isclose(per["rot"], want, atol=1e-5)  # lr 0: the same weights as above
    with_probe = model.sat_net.out[2].weight.grad.clone()
    optim.zero_grad()
    optimise(model, kendall, optim, batch, R_cv, t_vc, (2,), "truth")
    assert not torch.allclose(with_probe, model.sat_net.out[2].weight.grad)  # the term reaches the features


def test_the_basin_term_compares_each_wrong_heading_with_the_one_half_way_in_and_reaches_the_features():
    import dataclasses

    import frames
    from localizer.data import PairGenerator
    from localizer.losses import KendallWeights
    from localizer.model import SeedModel
    from localizer.projection import camera_matrices
    from localizer.train import basin_probe, optimise

    cfg = dataclasses.replace(tiny_config(), optimizer_input="gp")
    batch = PairGenerator(cfg, [SMALL], seed=0, run=4).batch(2)
    yaws, t, levels = basin_probe(batch, 2, (2.0, 6.0), torch.Generator().manual_seed(0))
    true = batch.yaw0 + torch.deg2rad(batch.target[:, 0])
    far, near = yaws[:, :2] - true[:, None], yaws[:, 2:] - true[:, None]
    assert yaws.shape == (2, 4) and torch.allclose(near, 0.5 * far) and torch.equal(t, batch.target[:, 1:])
    assert levels == (8, 4, 2)
    assert bool(((torch.rad2deg(far).abs() >= 2.0 - 1e-4) & (torch.rad2deg(far).abs() <= 6.0 + 1e-4)).all())
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    torch.manual_seed(0)
    model, kendall = SeedModel(cfg), KendallWeights(init_pose=50.0)
    with torch.no_grad():  # each column is the cosine of the optimizer's view at that heading
        fg, (fs, _) = model.ground_net(batch.ground), model.sat_net(batch.sat)
        cos = model.basin_cosine(fg, fs, batch.K, R_cv, t_vc, yaws, t)
        f, m = model.optimizer_view(fg, batch.K, R_cv, t_vc, yaws[:, 1], t, 4)
        ref = ((f * fs[1]).sum(1, keepdim=True) * m).sum((1, 2, 3)) / m.sum((1, 2, 3))
    assert torch.allclose(cos[4][:, 1], ref, atol=1e-5)
    optim = torch.optim.SGD(list(model.parameters()) + list(kendall.parameters()), lr=0.0)
    _, _, lt, per = optimise(model, kendall, optim, batch, R_cv, t_vc, (2,), "truth", None, (yaws, t, levels))
    term = {lv: torch.nn.functional.softplus(10.0 * (c[:, :2] - c[:, 2:])).mean() for lv, c in cos.items()}
    assert torch.isclose(per["basin"], torch.stack(list(term.values())).mean(), atol=1e-5)
    assert torch.isclose(lt, per[2] + per["basin"])
    with_basin = model.ground_net.out[1].weight.grad.clone()
    optim.zero_grad()
    optimise(model, kendall, optim, batch, R_cv, t_vc, (2,), "truth")
    assert not torch.allclose(with_basin, model.ground_net.out[1].weight.grad)  # the term reaches the features
    optim.zero_grad()
    _, _, _, coarse = optimise(model, kendall, optim, batch, R_cv, t_vc, (2,), "truth", None, (yaws, t, (8, 4)))
    assert torch.isclose(coarse["basin"], (term[8] + term[4]) / 2, atol=1e-5)  # the levels named alone


def test_bad_triplet_levels_are_clear_errors(tmp_path):
    from localizer.train import TrainConfig

    with pytest.raises(CvloopError, match="read-out level 2"):
        TrainConfig(triplet_levels=(8, 4))
    with pytest.raises(CvloopError, match="levels are"):
        TrainConfig(triplet_levels=(16, 2))
    with pytest.raises(CvloopError, match="rotation_negatives"):
        TrainConfig(rotation_negatives=2, rotation_negative_deg=(5.0, 1.0))
    with pytest.raises(CvloopError, match="heading_basin_levels"):
        TrainConfig(heading_basin=2, heading_basin_levels=(8, 3))
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(CvloopError, match="start_toward_truth"):
            TrainConfig(start_toward_truth=bad)
    for share, deg in ((1.5, 2.0), (float("nan"), 2.0), (0.5, 0.0), (0.5, 12.0)):
        with pytest.raises(CvloopError, match="near_heading_share"):
            TrainConfig(near_heading_share=share, near_heading_deg=deg)


def test_the_start_is_pulled_a_drawn_share_toward_the_true_translation(monkeypatch):
    """start_pull: shares uniform in [0, share], drawn from the generator alone (the same seed, the same shares),
    with the batch's true translation; recipe_step hands them to the forward only when the recipe asks."""
    from types import SimpleNamespace

    import localizer.train as train_mod
    from localizer.train import start_pull

    target = torch.tensor([[1.0, 3.0, -2.0]] * 400)
    b = SimpleNamespace(target=target)
    u, t = start_pull(b, 0.6, torch.Generator().manual_seed(3))
    again, _ = start_pull(b, 0.6, torch.Generator().manual_seed(3))
    assert u.shape == (400,) and torch.equal(u, again) and torch.equal(t, target[:, 1:])
    assert float(u.min()) >= 0.0 and float(u.max()) <= 0.6 and float(u.max()) > 0.5 and float(u.min()) < 0.1
    seen = []
    monkeypatch.setattr(train_mod, "optimise", lambda *a: seen.append(a[-1]))
    g = torch.Generator().manual_seed(3)
    train_mod.recipe_step(None, None, None, b, None, None, train_mod.TrainConfig(), g, g)
    train_mod.recipe_step(None, None, None, b, None, None, train_mod.TrainConfig(start_toward_truth=0.6), g,
                          torch.Generator().manual_seed(3))
    assert seen[0] is None and torch.equal(seen[1][0], u)


def test_a_resumed_run_with_other_log_columns_keeps_the_old_log(tmp_path):
    from localizer.train import _open_log

    log = tmp_path / "train_log.csv"
    log.write_text("step,loss,pose_l1,triplet,lr,samples_per_s,wall_s\n10,1,1,1,1,1,1\n")
    _open_log(log, ["step", "loss", "triplet_8"])
    assert log.read_text() == "step,loss,triplet_8\n"
    assert (tmp_path / "train_log.1.csv").read_text().startswith("step,loss,pose_l1")
    log.write_text("step,loss,triplet_8\n5,1,1\n6,1,1\n")
    _open_log(log, ["step", "loss", "triplet_8"], 5)  # same columns: keep appending after the step resumed at
    assert log.read_text() == "step,loss,triplet_8\n5,1,1\n"


def _ddp_worker(rank, world_size, port, cfg_path, out):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world_size))
    import localizer.train
    from localizer.train import load_config, train

    made = []  # the rank's Kendall weights, which train() does not return
    trainable = localizer.train.trainable
    localizer.train.trainable = lambda *a, **k: made.append(trainable(*a, **k)) or made[-1]
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world_size)
    from pathlib import Path

    _, model = train(load_config(cfg_path), Path(out), progress=False)
    # for the test to compare ranks
    torch.save({**model.state_dict(), **{f"kendall.{k}": v for k, v in made[0][1].state_dict().items()}},
               Path(out) / f"weights-rank{rank}.pt")
    torch.distributed.barrier()
    torch.distributed.destroy_process_group()


def test_a_recipes_batch_and_threads_are_shared_by_its_ddp_ranks():
    from localizer.train import TrainConfig, rank_share

    tc = TrainConfig(batch=4, threads=2)
    assert rank_share(tc, 1, 1) == (4, 2)
    assert rank_share(tc, 2, 2) == (2, 1)  # two processes on one machine
    assert rank_share(tc, 4, 1) == (1, 2)  # one process on each of four machines
    assert rank_share(TrainConfig(batch=4, threads=1), 2, 2) == (2, 1)
    with pytest.raises(CvloopError, match="batch 4: not a multiple of the 3 DDP ranks"):
        rank_share(tc, 3, 3)


@pytest.mark.slow  # DDP on two processes
def test_ddp_two_cpu_processes_on_gloo(tmp_path):
    import torch.multiprocessing as mp

    from localizer.losses import KendallWeights

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "ddp"
    mp.spawn(_ddp_worker, args=(2, port, _config(tmp_path, 2), str(out)), nprocs=2, join=True)
    ckpt = load_checkpoint(out / "checkpoint.pt")
    assert ckpt["step"] == 2
    w0 = torch.load(out / "weights-rank0.pt", weights_only=True)
    w1 = torch.load(out / "weights-rank1.pt", weights_only=True)
    # Each rank drew its own samples; with the gradients averaged their weights stay identical, the Kendall
    # weights' too, and moved from their start.
    assert all(torch.equal(w0[k], w1[k]) for k in w0)
    assert all(torch.equal(w0[k], ckpt["model"][k]) for k in w0 if not k.startswith("kendall."))
    assert torch.equal(w0["kendall.log_var"], ckpt["kendall"]["log_var"])
    assert not torch.equal(w0["kendall.log_var"], KendallWeights().log_var.detach())


def test_a_trained_checkpoint_localizes_through_eval(tmp_path):
    """The wiring: cvloop train -> checkpoint -> cvloop eval --checkpoint (a tiny, barely trained model)."""
    import json

    from localizer.query_splits import make_split, save_split

    out = tmp_path / "model"
    assert main(["train", "--config", _config(tmp_path, 1), "--out", str(out), "--quiet"]) == 0
    split = save_split(
        tmp_path / "s.json",
        "test2",
        make_split("test2", 2, seed=1, worlds=[SMALL]),
        "test",
        1,
        20.0,
        10.0,
    )
    ev = tmp_path / "eval"
    assert (
        main(["eval", "--checkpoint", str(out / "checkpoint.pt"), "--split", str(split), "--quiet", "--out", str(ev)])
        == 0
    )
    m = json.loads((ev / "metrics.json").read_text())
    assert m["n"] == 2 and m["localizer"] == str(out / "checkpoint.pt")  # named by its path, not as the shipped seed


def test_ablation_without_a_shipped_checkpoint_says_so(tmp_path, capsys, monkeypatch):
    import localizer.registry

    monkeypatch.setattr(localizer.registry, "CHECKPOINT_DIR", tmp_path / "empty")
    assert (
        main(["eval", "--localizer", "seed-gp", "--split", "test2", "--n", "1", "--quiet", "--out", str(tmp_path)]) == 2
    )
    assert "no shipped checkpoint" in capsys.readouterr().err


@pytest.mark.slow  # a training process stopped by a signal (in-process: the test after this one)
def test_sigterm_writes_a_checkpoint(tmp_path):
    """A stopped background job (SIGTERM) leaves a checkpoint of the step it reached."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "term"
    cfg = _config(tmp_path, 1000)
    proc = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.cli", "train", "--config", cfg, "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    log = out / "train_log.csv"
    deadline = time.time() + 120
    while time.time() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 4):
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    assert proc.returncode != 0
    step = load_checkpoint(out / "checkpoint.pt")["step"]
    logged = int((out / "train_log.csv").read_text().splitlines()[-1].split(",")[0])
    assert step >= logged >= 3  # the step it had reached when stopped, at least the last logged one


def test_a_stop_in_the_middle_of_a_step_checkpoints_that_whole_step(tmp_path, monkeypatch):
    """SIGTERM arriving after the third optimiser update, before the loop counts it: the checkpoint is
    that of an uninterrupted three-step run (weights and step agree), not weights of step 3 labelled 2."""
    import signal

    import localizer.train as lt

    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    assert main(["train", "--config", _config(tmp_path, 10), "--out", str(straight), "--until", "3", "--quiet"]) == 0
    real, calls = lt.optimise, []

    def optimise_then_term(*a, **k):
        out = real(*a, **k)
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return out

    monkeypatch.setattr(lt, "optimise", optimise_then_term)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        lt.train(lt.load_config(_config(tmp_path, 10)), stopped, progress=False)
    assert len(calls) == 3
    a, b = load_checkpoint(straight / "checkpoint.pt"), load_checkpoint(stopped / "checkpoint.pt")
    assert a["step"] == b["step"] == 3
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert signal.getsignal(signal.SIGTERM) == before  # the train loop's handler is taken down again


def test_an_ablation_starts_from_a_seed_checkpoint_without_its_transformer(tmp_path):
    import dataclasses

    from localizer.losses import KendallWeights
    from localizer.model import SeedModel
    from localizer.train import init_weights, load_config

    full = tmp_path / "full"
    assert main(["train", "--config", _config(tmp_path, 2), "--out", str(full), "--quiet"]) == 0
    src = load_checkpoint(full / "checkpoint.pt")
    gp_cfg = dataclasses.replace(load_config(_config(tmp_path, 2)).model, use_transformer=False)
    gp, kendall = SeedModel(gp_cfg), KendallWeights()
    left_over = init_weights(gp, kendall, full / "checkpoint.pt")
    assert left_over and all(k.startswith("attention.") for k in left_over)
    for k, v in gp.state_dict().items():
        assert torch.equal(v, src["model"][k]), k
    assert torch.equal(kendall.log_var.detach(), src["kendall"]["log_var"])
    # Through `cvloop train`: the ablation's run records where it started.
    cfg = tmp_path / "gp.toml"
    cfg.write_text(
        TINY.replace("STEPS", "1")
        .replace("search_m = 16.0", "search_m = 16.0\nuse_transformer = false")
        .replace("[train]", f'[train]\ninit_from = "{full / "checkpoint.pt"}"')
    )
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "gp"), "--quiet"]) == 0
    assert model_from_checkpoint(tmp_path / "gp" / "checkpoint.pt").attention is None
    assert '"init_from"' in (tmp_path / "gp" / "config.json").read_text()
    # Exported to ship: the same weights, no optimiser state, no path of this machine.
    from localizer.checkpoint import export_checkpoint

    shipped = load_checkpoint(export_checkpoint(tmp_path / "gp" / "checkpoint.pt", tmp_path / "gp-ship.pt"))
    run = load_checkpoint(tmp_path / "gp" / "checkpoint.pt")
    assert "optim" not in shipped and all(torch.equal(shipped["model"][k], v) for k, v in run["model"].items())
    assert shipped["config"]["train"]["init_from"] == "checkpoint.pt"  # outside the repository: the name alone
    # Serving fields may be set on export; the weights' fields may not.
    served = export_checkpoint(tmp_path / "gp" / "checkpoint.pt", tmp_path / "gp-ys.pt", {"yaw_search_deg": 4.0})
    assert model_from_checkpoint(served).cfg.yaw_search() == (tuple(float(k) for k in range(-4, 5)), 4)
    with pytest.raises(CvloopError, match="only the serving fields"):
        export_checkpoint(tmp_path / "gp" / "checkpoint.pt", tmp_path / "bad.pt", {"width": 8})
    # A checkpoint of another width is not an ablation of this model.
    wide = SeedModel(dataclasses.replace(gp_cfg, width=8))
    with pytest.raises(CvloopError, match="does not fit"):
        init_weights(wide, KendallWeights(), full / "checkpoint.pt")
    # With the fixed image channels, each learned feature head keeps the checkpoint's first rows.
    img = SeedModel(dataclasses.replace(gp_cfg, image_weight=0.5))
    init_weights(img, KendallWeights(), full / "checkpoint.pt")
    heads = [k for k in img.state_dict() if ".out." in k]
    assert heads and all(img.state_dict()[k].shape[0] == src["model"][k].shape[0] - 3 for k in heads)
    for k, v in img.state_dict().items():
        assert torch.equal(v, src["model"][k][: v.shape[0]] if k in heads else src["model"][k]), k


def _is_fine_tune_served_with_the_search(checkpoint: str, config: str, base: str):
    """Assert that localizer/checkpoints/CHECKPOINT is the run of localizer/configs/CONFIG from the checkpoint
    BASE, shipped without its optimizer state and served with the rotation search; returns (checkpoint, config)."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config

    cfg = load_config(str(CHECKPOINT_DIR.parent / "configs" / config))
    ckpt = load_checkpoint(CHECKPOINT_DIR / checkpoint)
    assert ckpt["config"]["train"]["init_from"] == f"localizer/checkpoints/{base}"
    assert Path(cfg.train.init_from).resolve() == (CHECKPOINT_DIR / base).resolve()
    assert ckpt["step"] == cfg.train.steps and "optim" not in ckpt
    served = dataclasses.replace(cfg.model, yaw_search_deg=10.0, yaw_search_step_deg=2.0, yaw_search_level=2)
    assert model_from_checkpoint(CHECKPOINT_DIR / checkpoint).cfg == served
    return ckpt, cfg


def test_the_default_seed_before_is_its_config_fine_tuned_from_the_base_checkpoint_served_with_the_search():
    """localizer/checkpoints/seed-cpu-rot.pt (the shipped seed before the fifth restart candidate): the base run
    fine-tuned with rotation negatives (localizer/configs/seed-rot.toml), served with a rotation search."""
    _is_fine_tune_served_with_the_search("seed-cpu-rot.pt", "seed-rot.toml", "seed-cpu.pt")


def test_the_shipped_seed_is_the_lanes_cycle_served_with_the_paper_s_pipeline():
    """``seed`` is the lanes cycle's candidate (the one-way cycle again with roads of three and four lanes among its
    worlds, half its priors near the true heading): no rotation search, one pass, the heading kept within the stated
    range (its provenance: the parametrised stage test below)."""
    from localizer.registry import SHIPPED, shipped_checkpoint

    assert SHIPPED["seed"] == "seed-prior-readout-basin-coarse-12000-restart12-near-lanes.pt"
    cfg = model_from_checkpoint(shipped_checkpoint("seed")).cfg
    assert cfg.yaw_search() is None and cfg.serve_passes == 1 and cfg.heading_within_prior
    assert cfg.tile_frame == "prior" and cfg.optimizer_start == "readout"


def test_every_checkpoint_is_in_the_checkpoint_table_and_the_shipped_names_point_where_it_says():
    """docs/checkpoints.md names every file in localizer/checkpoints/ and no file that is not there, and its table of
    the shipped names agrees with ``localizer.registry.SHIPPED``."""
    import re

    from localizer.registry import CHECKPOINT_DIR, SHIPPED

    text = (CHECKPOINT_DIR.parents[1] / "docs" / "checkpoints.md").read_text()
    named = set(re.findall(r"`([\w.-]+\.pt)`", text))
    assert named == {p.name for p in CHECKPOINT_DIR.glob("*.pt")}
    for name, file in SHIPPED.items():
        assert f"| `{name}` | `{file}` |" in text
    assert f"**`{SHIPPED['seed']}`** (`seed`)" in text


@pytest.mark.parametrize(
    "checkpoint, config, field, value",
    [
        ("seed-cpu-lat.pt", "seed-lat.toml", "truth_lateral_m", 1.6),
        ("seed-cpu-junction.pt", "seed-junction.toml", "near_junction_share", 0.5),
    ],
)
def test_each_candidate_is_its_config_fine_tuned_from_the_default_seed_before(checkpoint, config, field, value):
    """The candidates in localizer/checkpoints fine-tuned from seed-cpu-rot.pt (see their configs' headers): the
    lane-wide one and the one trained with half its truths near junctions; not the default."""
    from localizer.registry import SHIPPED

    assert SHIPPED["seed"] != checkpoint
    cand, cfg = _is_fine_tune_served_with_the_search(checkpoint, config, "seed-cpu-rot.pt")
    assert cand["config"]["train"][field] == getattr(cfg.train, field) == value


@pytest.mark.parametrize("name", ["seed-gp", "seed-nounc"])
def test_the_shipped_ablation_configs_start_from_the_base_seed_checkpoint(name):
    from localizer.losses import KendallWeights
    from localizer.model import SeedModel
    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import init_weights, load_config

    cfg = load_config(str(CHECKPOINT_DIR.parent / "configs" / f"{name}.toml"))
    assert (cfg.model.use_transformer, cfg.model.use_uncertainty) == (
        (False, True) if name == "seed-gp" else (True, False)
    )
    left_over = init_weights(SeedModel(cfg.model), KendallWeights(), cfg.train.init_from)
    assert bool(left_over) == (name == "seed-gp")
    # ... and the shipped ablation is that configuration, loaded strictly.
    shipped = load_checkpoint(CHECKPOINT_DIR / f"{name}-cpu.pt")
    assert shipped["config"]["train"]["init_from"] == "localizer/checkpoints/seed-cpu.pt"
    assert model_from_checkpoint(CHECKPOINT_DIR / f"{name}-cpu.pt").cfg == cfg.model


def test_the_triplet_can_correlate_at_the_true_yaw():

    import frames
    from localizer.model import SeedModel
    from localizer.projection import camera_matrices, scale_intrinsics
    from localizer.train import TrainConfig

    torch.manual_seed(0)
    cfg = tiny_config()
    model = SeedModel(cfg).eval()
    K = scale_intrinsics(torch.as_tensor(frames.Intrinsics.kitti_like().K, dtype=torch.float32), 128 / 512)[
        None
    ].repeat(2, 1, 1)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    ground, sat = torch.rand(2, 3, 32, 128), torch.rand(2, 3, 128, 128)
    yaw0, yaw_true = torch.tensor([0.3, -1.0]), torch.tensor([0.4, -1.1])
    with torch.no_grad():
        est = model(ground, sat, K, R_cv, t_vc, yaw0)
        tru = model(ground, sat, K, R_cv, t_vc, yaw0, score_yaw=yaw_true)
        fg = model.ground_net(ground)
        fs, us = model.sat_net(sat)
        direct = model.level_scores(fg, fs, us, K, R_cv, t_vc, yaw_true, sat_px=128)[2]
    assert torch.allclose(tru["scores"], direct, atol=1e-6)
    assert not torch.allclose(est["scores"], tru["scores"], atol=1e-4)  # the untrained estimate stays at yaw0
    assert torch.equal(est["yaw"], tru["yaw"])  # the pose path is the same; only the correlation moved
    with pytest.raises(CvloopError, match="triplet_at"):
        TrainConfig(triplet_at="prior")


def test_training_with_the_triplet_at_the_true_yaw_runs_and_records_it(tmp_path):
    cfg = tmp_path / "truth.toml"
    cfg.write_text(TINY.replace("STEPS", "1").replace("[train]", '[train]\ntriplet_at = "truth"'))
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "t"), "--quiet"]) == 0
    assert load_checkpoint(tmp_path / "t" / "checkpoint.pt")["config"]["train"]["triplet_at"] == "truth"


def test_training_samples_its_truths_as_wide_as_its_config_says(tmp_path, monkeypatch):
    import localizer.data

    asked = []
    real = localizer.data.sample_poses

    def recording(world, n, rng, lateral_m=0.5, junction_share=0.0, junction_m=30.0):
        asked.append((lateral_m, junction_share, junction_m))
        return real(world, n, rng, lateral_m, junction_share, junction_m)

    monkeypatch.setattr(localizer.data, "sample_poses", recording)
    cfg = tmp_path / "wide.toml"
    cfg.write_text(
        TINY.replace("STEPS", "1").replace(
            "[train]", "[train]\ntruth_lateral_m = 1.25\nnear_junction_share = 0.25\nnear_junction_m = 12.0"
        )
    )
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "w"), "--quiet"]) == 0
    # every training truth drawn up to 1.25 m off its lane centre, a quarter within 12 m of a junction
    assert asked and set(asked) == {(1.25, 0.25, 12.0)}
    assert load_checkpoint(tmp_path / "w" / "checkpoint.pt")["config"]["train"]["truth_lateral_m"] == 1.25


def test_validation_keeps_the_best_weights_by_their_val_score(tmp_path):
    """val_every evaluates a stored split's pairs with the paper's pipeline and keeps the best step's weights."""
    from localizer.query_splits import make_split, save_split

    queries = make_split("val", 4, seed=9, worlds=[SMALL])
    split = save_split(tmp_path / "val.json", "val", queries, "make_split(val, 4)", 9, 20.0, 10.0)
    cfg = tmp_path / "val.toml"
    cfg.write_text(TINY.replace("STEPS", "4") + f'val_every = 2\nval_n = 3\nval_split = "{split.as_posix()}"\n')
    out = tmp_path / "v"
    assert main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    rows = (out / "val_log.csv").read_text().splitlines()
    assert rows[0].startswith("step,score,heading_within_1deg") and [r.split(",")[0] for r in rows[1:]] == ["2", "4"]
    best = __import__("json").loads((out / "best.json").read_text())
    scores = {int(r.split(",")[0]): float(r.split(",")[1]) for r in rows[1:]}
    assert best["n"] == 3 and best["score"] == pytest.approx(max(scores.values()), abs=1e-4)
    assert best["step"] == min(s for s, v in scores.items() if v == max(scores.values()))  # the first best
    assert load_checkpoint(out / "best.pt")["step"] == best["step"]
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # redrawn at each evaluation
    with pytest.raises(CvloopError, match="val_every"):
        from localizer.train import TrainConfig

        TrainConfig(val_every=-1)


def test_a_run_resumed_after_an_interruption_logs_each_step_once(tmp_path):
    """An interrupted run's rows past its last checkpoint (train and val) are dropped on ``--resume``, which logs
    those steps again: each step once, in order."""
    from localizer.query_splits import make_split, save_split

    queries = make_split("val", 4, seed=9, worlds=[SMALL])
    split = save_split(tmp_path / "val.json", "val", queries, "make_split(val, 4)", 9, 20.0, 10.0)
    cfg = tmp_path / "val.toml"
    cfg.write_text(TINY.replace("STEPS", "4") + f'val_every = 2\nval_n = 3\nval_split = "{split.as_posix()}"\n')
    out = tmp_path / "r"
    assert main(["train", "--config", str(cfg), "--out", str(out), "--quiet", "--until", "2"]) == 0
    train_log, val_log = out / "train_log.csv", out / "val_log.csv"
    last = train_log.read_text().splitlines()[-1]
    # what a run killed after step 3 (its checkpoint still at 2) leaves behind
    train_log.write_text(train_log.read_text() + "3" + last[last.index(","):] + "\n")
    val_log.write_text(val_log.read_text() + "3" + val_log.read_text().splitlines()[-1][1:] + "\n")
    assert main(["train", "--config", str(cfg), "--out", str(out), "--quiet", "--resume"]) == 0
    assert [r.split(",")[0] for r in train_log.read_text().splitlines()[1:]] == ["1", "2", "3", "4"]
    assert [r.split(",")[0] for r in val_log.read_text().splitlines()[1:]] == ["2", "4"]


def _started_from_its_base(cfg):
    """A model of ``cfg.model`` started by ``init_weights`` from ``cfg.train.init_from`` (``init_fresh`` kept fresh):
    (its weights, its own initialisation before that, the base checkpoint's weights)."""
    from localizer.losses import KendallWeights
    from localizer.model import SeedModel
    from localizer.train import init_weights

    torch.manual_seed(0)
    model = SeedModel(cfg.model)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    init_weights(model, KendallWeights(), cfg.train.init_from, cfg.train.init_fresh)
    return model.state_dict(), before, load_checkpoint(cfg.train.init_from)["model"]


def test_a_run_with_fresh_optimizers_starts_from_the_base_checkpoint_for_everything_else():
    """localizer/configs/seed-prior.toml: the pose optimizer takes two more input channels than the base's, so it
    starts afresh (``init_fresh``); every other weight is the base checkpoint's. Without ``init_fresh`` the same
    model does not fit the checkpoint."""
    from localizer.losses import KendallWeights
    from localizer.model import SeedModel
    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import init_weights, load_config

    cfg = load_config(str(CHECKPOINT_DIR.parent / "configs" / "seed-prior.toml"))
    assert cfg.model.tile_frame == "prior" and cfg.train.init_fresh == ("optimizers.",)
    state, before, base = _started_from_its_base(cfg)
    for k, v in state.items():
        assert torch.equal(v, before[k] if k.startswith("optimizers.") else base[k]), k
    with pytest.raises(CvloopError, match="does not fit"):
        init_weights(SeedModel(cfg.model), KendallWeights(), cfg.train.init_from)


def test_the_pose_optimizers_learn_at_their_own_rate_when_the_config_scales_it(tmp_path):
    """``optimizer_lr_scale``: the pose optimizers' parameters in a group of their own whose rate the schedule sets
    to that multiple of the rest's; every parameter is in exactly one group. A prior-frame run trains and
    resumes with it."""
    from localizer.train import load_config, trainable

    cfg_path = tmp_path / "scaled.toml"
    cfg_path.write_text(TINY.replace("STEPS", "2").replace("[train]", "[train]\noptimizer_lr_scale = 10.0\nlr = 2e-4")
                        .replace("search_m = 16.0", 'search_m = 16.0\ntile_frame = "prior"'))
    cfg = load_config(str(cfg_path))
    model, kendall, optim = trainable(cfg, torch.device("cpu"))
    rest, opt = optim.param_groups
    assert {id(p) for p in opt["params"]} == {id(p) for p in model.optimizers.parameters()}
    n_all = len(list(model.parameters())) + len(list(kendall.parameters()))
    assert len(rest["params"]) + len(opt["params"]) == n_all
    assert (rest["lr"], opt["lr"]) == pytest.approx((2e-4, 2e-3))
    assert main(["train", "--config", str(cfg_path), "--out", str(tmp_path / "run"), "--quiet", "--until", "1"]) == 0
    assert main(["train", "--config", str(cfg_path), "--out", str(tmp_path / "run"), "--quiet", "--resume"]) == 0
    groups = load_checkpoint(tmp_path / "run" / "checkpoint.pt")["optim"]["param_groups"]
    assert [g["lr"] / groups[0]["lr"] for g in groups] == pytest.approx([1.0, 10.0])
    assert model_from_checkpoint(tmp_path / "run" / "checkpoint.pt").cfg.tile_frame == "prior"


def test_a_run_that_trains_one_module_leaves_every_other_weight_as_it_started(tmp_path):
    """``train_only``: after real steps from a checkpoint only the named module's weights have moved (the other
    weights and the Kendall weights are the start's, bit for bit, and take no gradient); Adam holds the named ones
    alone; a prefix that names no weight is a clear error."""
    from localizer.train import load_config, trainable

    base = tmp_path / "base"
    assert main(["train", "--config", _config(tmp_path, 1), "--out", str(base), "--quiet"]) == 0
    start = load_checkpoint(base / "checkpoint.pt")
    cfg_path = tmp_path / "only.toml"
    cfg_path.write_text(TINY.replace("STEPS", "3").replace(
        "[train]", f'[train]\ninit_from = "{base / "checkpoint.pt"}"\ntrain_only = ["optimizers.2."]'))
    model, kendall, optim = trainable(load_config(str(cfg_path)), torch.device("cpu"))
    named = {id(p) for n, p in model.named_parameters() if n.startswith("optimizers.2.")}
    assert {id(p) for g in optim.param_groups for p in g["params"]} == named
    assert not any(p.requires_grad for p in kendall.parameters())
    assert main(["train", "--config", str(cfg_path), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    after = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    moved = {k for k, v in after["model"].items() if not torch.equal(v, start["model"][k])}
    assert moved and all(k.startswith("optimizers.2.") for k in moved), sorted(moved)[:3]
    assert all(torch.equal(v, start["kendall"][k]) for k, v in after["kendall"].items())
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace("STEPS", "1").replace("[train]", '[train]\ntrain_only = ["optimisers."]'))
    with pytest.raises(CvloopError, match="name no weights"):
        trainable(load_config(str(bad)), torch.device("cpu"))


COARSE_BASIN = {"heading_basin": 2, "heading_basin_levels": (8, 4)}


@pytest.mark.parametrize("name, fields, train_fields", [
    ("seed-prior-readout-img", {"image_weight": 0.5}, {}),
    ("seed-prior-readout-g2s", {"optimizer_input": "g2s"}, {}),
    ("seed-prior-readout-optimg", {"optimizer_image": 0.5}, {}),
    ("seed-prior-readout-optimg2", {"optimizer_image": 0.5, "optimizer_image_levels": (2,)}, {}),
    ("seed-prior-readout-basin", {}, {"heading_basin": 2}),
    ("seed-prior-readout-basin-gn", {"optimizer_gradient": True}, {"heading_basin": 2}),
    ("seed-prior-readout-basin-coarse-dim64", {"optimizer_dim": 64}, COARSE_BASIN),
    ("seed-prior-readout-basin-eighth", {}, {"heading_basin": 2, "heading_basin_levels": (8,)}),
    ("seed-prior-readout-basin-coarse-l84", {"optimizer_levels": (8, 4)}, COARSE_BASIN),
    ("seed-prior-readout-basin-coarse-long-junction", {}, {**COARSE_BASIN, "steps": 3000, "val_every": 250,
                                                          "near_junction_share": 0.5}),
    ("seed-prior-readout-basin-coarse-long-more", {}, {**COARSE_BASIN, "steps": 1500, "val_every": 250, "seed": 8,
                                                      "init_from": "seed-prior-readout-basin-coarse-long.pt",
                                                      "init_fresh": ()}),
    ("seed-prior-readout-basin-coarse-6000-fine2", {"optimizer_image": 0.5, "optimizer_image_levels": (2,)},
     {"steps": 1000, "seed": 8, "val_every": 125, "triplet_levels": (2,),
      "init_from": "seed-prior-readout-basin-coarse-6000.pt", "init_fresh": ("optimizers.2.",),
      "train_only": ("optimizers.2.",)}),
    ("seed-prior-readout-basin-coarse-6000-g2s2", {"optimizer_g2s_levels": (2,)},
     {"steps": 500, "seed": 8, "val_every": 125, "triplet_levels": (2,),
      "init_from": "seed-prior-readout-basin-coarse-6000.pt", "init_fresh": ("optimizers.2.",),
      "train_only": ("optimizers.2.",)}),
    ("seed-prior-readout-basin-coarse-6000-g2s2w-rr",
     {"optimizer_g2s_levels": (2,), "optimizer_g2s_warp": True, "round_readout": True},
     {"steps": 500, "seed": 9, "val_every": 125, "triplet_levels": (2,),
      "init_from": "seed-prior-readout-basin-coarse-6000-g2s2w.pt", "init_fresh": (), "train_only": ("optimizers.",)}),
    ("seed-prior-readout-basin-coarse-6000-g2s2w-st",
     {"optimizer_g2s_levels": (2,), "optimizer_g2s_warp": True},
     {"steps": 500, "seed": 9, "val_every": 125, "triplet_levels": (2,), "start_toward_truth": 1.0,
      "init_from": "seed-prior-readout-basin-coarse-6000-g2s2w.pt", "init_fresh": (), "train_only": ("optimizers.",)}),
    ("seed-prior-readout-basin-coarse-overfit", {}, {**COARSE_BASIN, "steps": 2500, "val_every": 250}),
    ("seed-prior-readout-basin-coarse-12000-g2s2w", {"optimizer_g2s_levels": (2,), "optimizer_g2s_warp": True},
     {"steps": 500, "seed": 10, "val_every": 125, "triplet_levels": (2,),
      "init_from": "seed-prior-readout-basin-coarse-12000.pt", "init_fresh": ("optimizers.2.",),
      "train_only": ("optimizers.2.",)}),
])
def test_the_measured_readout_recipes_differ_from_it_in_the_fields_named_alone(name, fields, train_fields):
    """The recipes measured against seed-prior-readout.toml (docs/findings.md, not shipped) are that file with the
    [model] and [train] fields named here alone."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config

    configs = CHECKPOINT_DIR.parent / "configs"
    cfg, ro = load_config(str(configs / f"{name}.toml")), load_config(str(configs / "seed-prior-readout.toml"))
    if "init_from" in train_fields:  # a checkpoint named by its file in localizer/checkpoints/
        train_fields = {**train_fields, "init_from": str((CHECKPOINT_DIR / train_fields["init_from"]).resolve())}
        assert Path(train_fields["init_from"]).exists()
    assert cfg.model == dataclasses.replace(ro.model, **fields)
    assert cfg.train == dataclasses.replace(ro.train, **train_fields)
    assert not (CHECKPOINT_DIR / f"{name}.pt").exists()


def test_the_staged_candidate_is_its_configs_last_step_on_the_6000_step_weights():
    """localizer/checkpoints/seed-prior-readout-basin-coarse-6000-g2s2w.pt is its config's last step: seed-prior-readout
    with the fields named here, its fresh 1/2 pose optimizer trained alone on the 6000-step candidate (every other
    weight that checkpoint's, bit for bit), served with the heading kept within the stated range; not the default."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR, SHIPPED
    from localizer.train import load_config

    name, base = "seed-prior-readout-basin-coarse-6000-g2s2w", "seed-prior-readout-basin-coarse-6000"
    cfg = load_config(str(CHECKPOINT_DIR.parent / "configs" / f"{name}.toml"))
    ro = load_config(str(CHECKPOINT_DIR.parent / "configs" / "seed-prior-readout.toml"))
    assert cfg.model == dataclasses.replace(ro.model, optimizer_g2s_levels=(2,), optimizer_g2s_warp=True)
    assert cfg.train == dataclasses.replace(
        ro.train, steps=500, seed=8, val_every=125, triplet_levels=(2,), init_fresh=("optimizers.2.",),
        train_only=("optimizers.2.",), init_from=str((CHECKPOINT_DIR / f"{base}.pt").resolve()))
    ckpt, start = load_checkpoint(CHECKPOINT_DIR / f"{name}.pt"), load_checkpoint(CHECKPOINT_DIR / f"{base}.pt")
    assert "optim" not in ckpt and ckpt["step"] == cfg.train.steps
    assert ckpt["config"]["train"]["init_from"] == f"localizer/checkpoints/{base}.pt"
    moved = {k for k, v in ckpt["model"].items() if not torch.equal(v, start["model"][k])}
    assert moved and all(k.startswith("optimizers.2.") for k in moved)
    served = model_from_checkpoint(CHECKPOINT_DIR / f"{name}.pt").cfg
    assert served == dataclasses.replace(cfg.model, heading_within_prior=True)
    assert f"{name}.pt" not in SHIPPED.values()


@pytest.mark.parametrize("name, base, train_fields", [
    ("seed-prior-readout-basin-coarse-12000-tail", "seed-prior-readout-basin-coarse-12000",
     {"steps": 2500, "seed": 9, "lr": 1e-5, "lr_end": 2e-6}),
    ("seed-prior-readout-basin-coarse-12000-restart", "seed-prior-readout-basin-coarse-12000-tail",
     {"steps": 3000, "seed": 11}),
    ("seed-prior-readout-basin-coarse-12000-restart2", "seed-prior-readout-basin-coarse-12000-restart",
     {"steps": 3000, "seed": 12}),
    ("seed-prior-readout-basin-coarse-12000-restart3", "seed-prior-readout-basin-coarse-12000-restart2",
     {"steps": 3000, "seed": 13}),
    ("seed-prior-readout-basin-coarse-12000-restart4", "seed-prior-readout-basin-coarse-12000-restart3",
     {"steps": 3000, "seed": 14}),
    ("seed-prior-readout-basin-coarse-12000-restart5", "seed-prior-readout-basin-coarse-12000-restart4",
     {"steps": 3000, "seed": 15}),
    ("seed-prior-readout-basin-coarse-12000-restart6", "seed-prior-readout-basin-coarse-12000-restart5",
     {"steps": 3000, "seed": 16}),
    ("seed-prior-readout-basin-coarse-12000-restart7", "seed-prior-readout-basin-coarse-12000-restart6",
     {"steps": 3000, "seed": 17}),
    ("seed-prior-readout-basin-coarse-12000-restart8-near", "seed-prior-readout-basin-coarse-12000-restart7",
     {"steps": 3000, "seed": 18, "near_heading_share": 0.5, "near_heading_deg": 2.0}),
    ("seed-prior-readout-basin-coarse-12000-restart9-near-oneway",
     "seed-prior-readout-basin-coarse-12000-restart8-near",
     {"steps": 3000, "seed": 19, "near_heading_share": 0.5, "near_heading_deg": 2.0, "n_extra_worlds": 14}),
    ("seed-prior-readout-basin-coarse-12000-restart12-near-lanes",
     "seed-prior-readout-basin-coarse-12000-restart9-near-oneway",
     {"steps": 3000, "seed": 22, "near_heading_share": 0.5, "near_heading_deg": 2.0, "n_extra_worlds": 28}),
])
def test_the_stages_on_the_12000_step_weights_are_their_configs_best_validation_step(name, base, train_fields):
    """localizer/checkpoints/seed-prior-readout-basin-coarse-12000-{tail,restart,...,restart8-near,
    restart9-near-oneway,restart12-near-lanes}.pt: seed-prior-readout with the coarse basin, every module trained on
    from the checkpoint named (the tail: at the 12000-step run's dropped rate, 1e-5 then 2e-6; each restart: from the
    stage before, the rate back at 1e-4, then 1e-5; the eighth on with half its priors near the true heading, the
    ninth on with ``n_extra_worlds`` worlds beside the train split's: one-way roads, then also roads of three and four
    lanes) on fresh pairs; each step is one its config validated at, and each is served as its start is (the heading
    kept within the stated range, all three levels); candidates, not the default, but the lanes cycle (the shipped
    ``seed``)."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR, SHIPPED
    from localizer.train import load_config

    cfg = load_config(str(CHECKPOINT_DIR.parent / "configs" / f"{name}.toml"))
    ro = load_config(str(CHECKPOINT_DIR.parent / "configs" / "seed-prior-readout.toml"))
    fields = dict(train_fields)
    assert len(cfg.train.extra_worlds) == fields.pop("n_extra_worlds", 0)
    assert cfg.model == ro.model
    assert cfg.train == dataclasses.replace(
        ro.train, **COARSE_BASIN, **fields, val_every=250, init_fresh=(), extra_worlds=cfg.train.extra_worlds,
        init_from=str((CHECKPOINT_DIR / f"{base}.pt").resolve()))
    ckpt = load_checkpoint(CHECKPOINT_DIR / f"{name}.pt")
    assert "optim" not in ckpt and 0 < ckpt["step"] <= cfg.train.steps and ckpt["step"] % cfg.train.val_every == 0
    assert ckpt["config"]["train"]["init_from"] == f"localizer/checkpoints/{base}.pt"
    assert any(not torch.equal(v, load_checkpoint(CHECKPOINT_DIR / f"{base}.pt")["model"][k])
               for k, v in ckpt["model"].items())
    served = dataclasses.replace(cfg.model, heading_within_prior=True)
    assert model_from_checkpoint(CHECKPOINT_DIR / f"{name}.pt").cfg == served
    assert model_from_checkpoint(CHECKPOINT_DIR / f"{base}.pt").cfg == served
    assert (f"{name}.pt" in SHIPPED.values()) == name.endswith("-restart12-near-lanes")


def test_the_near_heading_cycles_are_the_plain_eighth_cycle_with_half_its_priors_near_the_true_heading():
    """localizer/configs/seed-prior-readout-basin-coarse-12000-restart8-near.toml is the plain eighth cycle's config
    (from the seventh candidate) with ``near_heading_share`` 0.5 within +-2 deg, nothing else; the ninth
    (``-restart9-near``) is the same from the eighth's weights with its own pair seed."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config

    configs = CHECKPOINT_DIR.parent / "configs"
    near = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart8-near.toml"))
    plain = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart8.toml"))
    assert near.model == plain.model and plain.train.near_heading_share == 0.0
    assert near.train == dataclasses.replace(plain.train, near_heading_share=0.5, near_heading_deg=2.0)
    seventh = CHECKPOINT_DIR / "seed-prior-readout-basin-coarse-12000-restart7.pt"
    assert Path(near.train.init_from) == seventh.resolve()
    ninth = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart9-near.toml"))
    eighth = CHECKPOINT_DIR / "seed-prior-readout-basin-coarse-12000-restart8-near.pt"
    assert ninth.model == near.model
    assert ninth.train == dataclasses.replace(near.train, seed=19, init_from=str(eighth.resolve()))



def test_the_wide_cycle_is_the_ninth_near_cycle_on_twice_the_worlds_none_of_them_held_out():
    """localizer/configs/seed-prior-readout-basin-coarse-12000-restart9-near-wide.toml is the ninth near cycle with
    ``extra_worlds``: 28 new worlds drawn beside the train split's, of new seeds, none of a held-out kind or
    kind-and-style (no highway, no urban spider, no suburban random: test2's)."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config
    from sim.spec import Style, WorldKind, parse_world_spec

    configs = CHECKPOINT_DIR.parent / "configs"
    wide = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart9-near-wide.toml"))
    ninth = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart9-near.toml"))
    assert wide.model == ninth.model and ninth.train.extra_worlds == ()
    assert wide.train == dataclasses.replace(ninth.train, extra_worlds=wide.train.extra_worlds)
    extra = [parse_world_spec(w) for w in wide.train.extra_worlds]
    assert len(extra) == 28 and wide.train.train_worlds == tuple(SPLIT_WORLDS["train"]) + wide.train.extra_worlds
    assert not {s.seed for s in extra} & {parse_world_spec(w).seed for w in SPLIT_WORLDS["train"]}
    assert len({s.seed for s in extra}) == 28
    held = {(WorldKind.SPIDER, Style.URBAN), (WorldKind.RANDOM, Style.SUBURBAN)}
    assert all(s.kind is not WorldKind.HIGHWAY and (s.kind, s.style) not in held for s in extra)
    assert {s.kind for s in extra} == {WorldKind.GRID, WorldKind.SPIDER, WorldKind.RANDOM}


def test_the_one_way_cycle_is_the_ninth_near_cycle_with_random_worlds_of_one_way_roads():
    """localizer/configs/seed-prior-readout-basin-coarse-12000-restart9-near-oneway.toml is the ninth near cycle with
    14 extra random worlds (new seeds, urban or rural: no held-out combination) whose roads are partly or wholly
    one-way (``bidi`` < 1)."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config
    from sim.spec import Style, WorldKind, parse_world_spec

    configs = CHECKPOINT_DIR.parent / "configs"
    one_way = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart9-near-oneway.toml"))
    ninth = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart9-near.toml"))
    assert one_way.model == ninth.model
    assert one_way.train == dataclasses.replace(ninth.train, extra_worlds=one_way.train.extra_worlds)
    extra = [parse_world_spec(w) for w in one_way.train.extra_worlds]
    assert len(extra) == 14 and all(s.kind is WorldKind.RANDOM and s.style is not Style.SUBURBAN for s in extra)
    assert all(s.get("bidi") < 1.0 for s in extra) and sum(s.get("bidi") == 0.0 for s in extra) >= 7
    assert not {s.seed for s in extra} & {parse_world_spec(w).seed for w in SPLIT_WORLDS["train"]}


NINTH = "seed-prior-readout-basin-coarse-12000-restart9-near-oneway"  # the one-way cycle


def _the_one_way_cycle_again(name: str, seed: int, n_more: int) -> list:
    """The world specs a config adds to the one-way cycle's: ``name`` must be that cycle (its model, its train
    fields) from its own weights (the ninth cycle's) with pair seed ``seed``, its 14 extra worlds first, then
    ``n_more`` of seeds no earlier cycle's worlds have."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config
    from sim.spec import parse_world_spec

    configs = CHECKPOINT_DIR.parent / "configs"
    cfg = load_config(str(configs / f"{name}.toml"))
    ninth = load_config(str(configs / f"{NINTH}.toml"))
    tenth = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart10-near-oneway.toml"))
    assert cfg.model == ninth.model
    assert cfg.train == dataclasses.replace(ninth.train, seed=seed, extra_worlds=cfg.train.extra_worlds,
                                            init_from=str((CHECKPOINT_DIR / f"{NINTH}.pt").resolve()))
    assert cfg.train.extra_worlds[:14] == ninth.train.extra_worlds
    more = [parse_world_spec(w) for w in cfg.train.extra_worlds[14:]]
    earlier = set(tenth.train.train_worlds) - set(cfg.train.extra_worlds[14:])  # the tenth's: every earlier cycle's
    seeds = {s.seed for s in more}
    assert len(more) == n_more and len(seeds) == n_more and not seeds & {parse_world_spec(w).seed for w in earlier}
    return more


def test_the_tenth_cycle_is_the_one_way_cycle_again_from_its_weights_with_twice_its_one_way_worlds():
    """localizer/configs/seed-prior-readout-basin-coarse-12000-restart10-near-oneway.toml is the one-way cycle from
    the shipped seed's weights (the one-way cycle's) with its own pair seed, its 14 extra worlds and 14 more of new
    seeds, random, urban or rural, partly or wholly one-way."""
    from sim.spec import Style, WorldKind

    more = _the_one_way_cycle_again("seed-prior-readout-basin-coarse-12000-restart10-near-oneway", 20, 14)
    assert all(s.kind is WorldKind.RANDOM and s.style is not Style.SUBURBAN and s.get("bidi") < 1.0 for s in more)


def test_the_grid_cycle_is_the_one_way_cycle_again_from_its_weights_with_grids_of_one_way_streets():
    """localizer/configs/seed-prior-readout-basin-coarse-12000-restart11-near-oneway-grid.toml is the one-way cycle
    from the shipped seed's weights (the one-way cycle's) with its own pair seed, its 14 random worlds and 10 grids of
    new seeds (none of the tenth cycle's) whose inner streets are partly or wholly one-way."""
    from sim.spec import WorldKind

    more = _the_one_way_cycle_again("seed-prior-readout-basin-coarse-12000-restart11-near-oneway-grid", 21, 10)
    assert all(s.kind is WorldKind.GRID and s.get("bidi") < 1.0 for s in more)


def test_the_lanes_cycle_is_the_one_way_cycle_again_from_its_weights_with_roads_of_three_and_four_lanes():
    """localizer/configs/seed-prior-readout-basin-coarse-12000-restart12-near-lanes.toml is the one-way cycle from
    the shipped seed's weights with its own pair seed, its 14 random one-way worlds and 14 worlds of new seeds (none
    of an earlier cycle's) whose roads have three or four lanes a direction: every kind of the train split, one-way
    and two-way."""
    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config
    from sim.spec import parse_world_spec

    more = _the_one_way_cycle_again("seed-prior-readout-basin-coarse-12000-restart12-near-lanes", 22, 14)
    grid = load_config(str(CHECKPOINT_DIR.parent / "configs"
                           / "seed-prior-readout-basin-coarse-12000-restart11-near-oneway-grid.toml"))
    assert not {s.seed for s in more} & {parse_world_spec(w).seed for w in grid.train.extra_worlds}
    assert all(s.get("lanes") >= 3 for s in more)
    assert {s.kind.value for s in more} == {"random", "grid", "spider"}
    assert {s.get("bidi") == 1.0 for s in more if s.kind.value != "spider"} == {True, False}


def test_the_lanes_cycle_again_is_the_lanes_cycle_from_its_own_weights_with_its_own_pair_seed():
    """localizer/configs/seed-prior-readout-basin-coarse-12000-restart13-near-lanes.toml is the lanes cycle (its
    model, its train fields, its worlds) from the lanes cycle's checkpoint with pair seed 23, nothing else."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config

    configs = CHECKPOINT_DIR.parent / "configs"
    lanes = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart12-near-lanes.toml"))
    again = load_config(str(configs / "seed-prior-readout-basin-coarse-12000-restart13-near-lanes.toml"))
    assert again.model == lanes.model
    assert again.train == dataclasses.replace(lanes.train, seed=23, init_from=str(
        (CHECKPOINT_DIR / "seed-prior-readout-basin-coarse-12000-restart12-near-lanes.pt").resolve()))


def test_training_worlds_may_not_share_a_seed_with_the_val_or_test2_worlds():
    from localizer.train import TrainConfig

    extra = ("grid:seed=131,blocks=2",)
    assert TrainConfig(extra_worlds=extra).train_worlds == tuple(SPLIT_WORLDS["train"]) + extra
    # val's grid seed, test2's spider seed, val-oneway's and val-lanes' grid seeds
    for bad in ("grid:seed=31,blocks=2", "random:seed=22,style=rural", "grid:seed=36", "random:seed=39"):
        with pytest.raises(CvloopError, match="seed"):
            TrainConfig(extra_worlds=(bad,))
    with pytest.raises(CvloopError, match="at least one"):
        TrainConfig(worlds=())

@pytest.mark.parametrize("stage", ["restart3", "restart4", "restart5"])
def test_the_two_pass_candidates_are_their_stage_served_in_two_passes(stage):
    """localizer/checkpoints/seed-prior-readout-basin-coarse-12000-{restart3,restart4,restart5}-2pass.pt: the stage's
    weights and step, its serving configuration but for ``serve_passes = 2`` (``python -m localizer.checkpoint ...
    --set serve_passes=2``); candidates, not the default."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR, SHIPPED

    name = f"seed-prior-readout-basin-coarse-12000-{stage}"
    base = load_checkpoint(CHECKPOINT_DIR / f"{name}.pt")
    two = load_checkpoint(CHECKPOINT_DIR / f"{name}-2pass.pt")
    assert two["step"] == base["step"] and two["model"].keys() == base["model"].keys()
    assert all(torch.equal(v, base["model"][k]) for k, v in two["model"].items())
    assert two["config"]["train"] == base["config"]["train"]
    cfg = model_from_checkpoint(CHECKPOINT_DIR / f"{name}.pt").cfg
    assert cfg.serve_passes == 1
    assert model_from_checkpoint(CHECKPOINT_DIR / f"{name}-2pass.pt").cfg == dataclasses.replace(cfg, serve_passes=2)
    assert f"{name}-2pass.pt" not in SHIPPED.values()


def test_the_image_channel_recipe_starts_its_heads_from_the_base_checkpoints_first_rows():
    """localizer/configs/seed-prior-readout-img.toml (``image_weight`` 0.5), from the base checkpoint (no image
    channels): each learned feature head keeps the base's first rows, the pose optimizers start fresh, all else is
    the base's."""
    from localizer.registry import CHECKPOINT_DIR
    from localizer.train import load_config

    cfg = load_config(str(CHECKPOINT_DIR.parent / "configs" / "seed-prior-readout-img.toml"))
    state, before, base = _started_from_its_base(cfg)
    for k, v in state.items():
        want = before[k] if k.startswith("optimizers.") else base[k][: v.shape[0]] if ".out." in k else base[k]
        assert torch.equal(v, want), k
    assert state["ground_net.out.2.weight"].shape[0] == base["ground_net.out.2.weight"].shape[0] - 3


@pytest.mark.parametrize("name, fields, train_fields, serving", [
    ("seed-prior", {}, {}, {}),
    ("seed-prior-gp", {"use_transformer": False}, {}, {}),
    ("seed-prior-nounc", {"use_uncertainty": False}, {}, {}),
    ("seed-prior-readout", {"optimizer_start": "readout"}, {}, {}),
    ("seed-prior-readout-gp", {"optimizer_start": "readout", "use_transformer": False}, {}, {}),
    ("seed-prior-readout-nounc", {"optimizer_start": "readout", "use_uncertainty": False}, {}, {}),
    ("seed-prior-readout-basin-coarse", {"optimizer_start": "readout"}, COARSE_BASIN,
     {"optimizer_levels": (8, 4), "heading_within_prior": True}),
    ("seed-prior-readout-basin-coarse-long", {"optimizer_start": "readout"}, {**COARSE_BASIN, "steps": 3000,
                                                                              "val_every": 250},
     {"optimizer_levels": (8, 4), "heading_within_prior": True}),
    ("seed-prior-readout-basin-coarse-6000", {"optimizer_start": "readout"}, {**COARSE_BASIN, "steps": 6000,
                                                                              "val_every": 250},
     {"optimizer_levels": (8, 4), "heading_within_prior": True}),
    ("seed-prior-readout-basin-coarse-12000", {"optimizer_start": "readout"}, {**COARSE_BASIN, "steps": 12000,
                                                                               "val_every": 250},
     {"heading_within_prior": True}),
    ("seed-prior-readout-basin-coarse-gp", {"optimizer_start": "readout", "use_transformer": False}, COARSE_BASIN, {}),
    ("seed-prior-readout-basin-coarse-nounc", {"optimizer_start": "readout", "use_uncertainty": False}, COARSE_BASIN,
     {}),
])
def test_the_prior_frame_candidates_are_their_configs_best_validation_step(name, fields, train_fields, serving):
    """localizer/checkpoints/seed-prior*.pt are the best val step of their configs, which differ from
    seed-prior.toml in the [model] and [train] fields named here alone (trained alike: the ablations; the
    optimizer's start; the coarse heading basin; its runs four, eight and sixteen times as long), served with the
    paper's pipeline and the serving fields named (set on export: the coarse-basin candidates up to 6000 steps
    without their 1/2 optimizer's updates, chosen on val, and with their heading kept within the stated range,
    chosen on val's narrow priors and in closed control)."""
    import dataclasses

    from localizer.registry import CHECKPOINT_DIR, SHIPPED
    from localizer.train import load_config

    configs = CHECKPOINT_DIR.parent / "configs"
    cfg, full = load_config(str(configs / f"{name}.toml")), load_config(str(configs / "seed-prior.toml"))
    assert cfg.train == dataclasses.replace(full.train, **train_fields)
    assert cfg.model == dataclasses.replace(full.model, **fields)
    assert cfg.model.tile_frame == "prior" and cfg.model.yaw_search() is None
    ckpt = load_checkpoint(CHECKPOINT_DIR / f"{name}.pt")
    assert "optim" not in ckpt and 0 < ckpt["step"] <= cfg.train.steps and ckpt["step"] % cfg.train.val_every == 0
    assert ckpt["config"]["train"]["init_from"] == "localizer/checkpoints/seed-cpu.pt"
    assert ckpt["config"]["train"]["steps"] == cfg.train.steps and ckpt["config"]["train"]["seed"] == cfg.train.seed
    assert model_from_checkpoint(CHECKPOINT_DIR / f"{name}.pt").cfg == dataclasses.replace(cfg.model, **serving)
    assert f"{name}.pt" not in SHIPPED.values()  # candidates, not the default (docs/findings.md)
