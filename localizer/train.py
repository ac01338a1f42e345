"""Training the seed model: ``cvloop train --config C --out DIR [--resume]``; DDP under torchrun.

``C`` is ``cpu`` / ``paper`` or a TOML file with a ``[model]`` table (SeedConfig fields) and a
``[train]`` table (TrainConfig fields). The resolved configuration is saved beside the checkpoint as
``config.json``; ``train_log.csv`` gets a row per logged step; ``checkpoint.pt`` (model, optimizer,
Kendall weights, step, generator state) is written atomically every ``checkpoint_every`` steps and
at the end. ``--resume`` continues from it. Under ``torchrun`` (WORLD_SIZE > 1) every rank draws its
own samples (seed + rank), gradients are averaged by DDP (gloo on CPU), rank 0 writes. An interrupt or SIGTERM
stops after the step in flight and writes its checkpoint. A run that validates (``val_every``) also keeps
``val_log.csv``, ``best.pt`` / ``best.json`` and ``curves.png`` (:class:`Validation`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from tqdm import tqdm

import frames
from errors import CvloopError
from localizer.backbone import IMAGE_CHANNELS
from localizer.checkpoint import load_checkpoint, save_checkpoint
from localizer.curves import plot_runs
from localizer.losses import KendallWeights, pose_l1, triplet, truth_uv
from localizer.model import CPU, LEVELS, PAPER, SeedConfig, SeedModel, torch_device
from localizer.projection import camera_matrices
from localizer.query_splits import HELD_OUT_SPLITS, SPLIT_WORLDS

PRIOR_ROT_DEG = 10.0  # the heading prior of training pairs, +- [deg] (the paper's)

@dataclass(frozen=True)
class TrainConfig:
    steps: int = 20000
    batch: int = 4  # samples a step, over all DDP ranks together (``rank_share``)
    lr: float = 1e-4  # to lr_end over the run, by lr_schedule
    lr_end: float = 1e-5
    # "linear": from lr to lr_end over ``steps``; "step": lr for the first ``lr_drop_frac`` of the steps,
    # then lr_end (the public code: 1e-4 for its first epoch of five, then 1e-5).
    lr_schedule: str = "linear"
    lr_drop_frac: float = 0.2
    checkpoint_every: int = 200
    log_every: int = 10
    seed: int = 0
    threads: int = 2  # torch threads of the machine, shared by its DDP ranks (``rank_share``)
    worlds: tuple[str, ...] = tuple(SPLIT_WORLDS["train"])
    # World specs drawn from beside ``worlds`` (``train_worlds``: the two together), so that a config widens the
    # training worlds without restating the train split's; neither may hold a world seed of a split of
    # ``query_splits.HELD_OUT_SPLITS`` (val, val-oneway, val-lanes, test2; a CvloopError).
    extra_worlds: tuple[str, ...] = ()
    run: int = 32  # samples drawn per (world, capture time) before it is replaced by a new draw
    # (world, capture time) pairs held at once, each sample drawn from one of them at random: a batch mixes
    # up to this many worlds (memory: this many worlds' sensors; 1: runs of ``run`` from one world).
    pool: int = 1
    # Levels whose correlation the triplet loss supervises (the mean over them). The paper supervises the
    # read-out level (1/2) and starts from ImageNet features; from scratch the coarser levels need a matching
    # signal of their own (docs/findings.md, "Training from scratch").
    triplet_levels: tuple[int, ...] = LEVELS
    # A checkpoint whose weights (and Kendall weights) start this run instead of a random init; the
    # optimiser state and the step count start afresh; a relative path is relative to the config file.
    # The ablations and the shipped seed are fine-tuned this way from the base seed checkpoint
    # (``localizer/configs/seed-gp.toml``, ``seed-nounc.toml``, ``seed-rot.toml``): the modules an ablation
    # removes are the only weights allowed to be missing or left over.
    init_from: str = ""
    # Module prefixes (e.g. "optimizers.") left at their fresh initialisation when starting from ``init_from``:
    # for a model whose pose optimizer takes other inputs than the checkpoint's (``optimizer_coords``, another
    # ``tile_frame``), the rest of the checkpoint still starts the run.
    init_fresh: tuple[str, ...] = ()
    # Module prefixes (e.g. "optimizers.2.") whose weights alone train; every other weight of the model and the
    # Kendall weights stay as they start (from ``init_from``), with no gradient taken for them. Empty:
    # all train. A stage that refines one part of a trained model leaves the rest's results as they were and
    # costs a forward pass and the part's backward.
    train_only: tuple[str, ...] = ()
    # The pose optimizers' learning rate as a multiple of the rest's (the schedule scales both): a fresh optimizer
    # beside features that start trained.
    optimizer_lr_scale: float = 1.0
    # The yaw at which the triplet loss's correlation is computed: "estimate" (the pose optimizer's) or
    # "truth" (the public code's translation branch): at the estimate, features are rewarded for matching
    # despite a heading error, i.e. for being rotation-tolerant, which starves the optimizer's heading.
    triplet_at: str = "estimate"
    # Rotation negatives (not in the paper; 0 = off): per sample, this many wrong headings (the true one +- a
    # magnitude uniform in ``rotation_negative_deg``, random sign) at the true translation; a triplet term per
    # level, softplus(gamma (cos_wrong - cos_true)) on the mean feature cosine (``SeedModel.aligned_cosine``),
    # added to the correlation loss: the read-out's triplet has no negative at another heading, so nothing
    # else asks the features to tell headings apart.
    rotation_negatives: int = 0
    rotation_negative_deg: tuple[float, float] = (1.0, 10.0)
    # A heading basin (not in the paper; 0 = off): per sample, this many headings off the true one (magnitude
    # uniform in ``rotation_negative_deg``, random sign) at the true translation, each against the heading half
    # as far off; a term per level, softplus(gamma (cos_far - cos_near)) on the mean cosine of what the pose
    # optimizer compares (``SeedModel.basin_cosine``). It asks for features whose match improves all the way in
    # to the true heading, so that the residual's local slope points at it from anywhere in the prior's range.
    heading_basin: int = 0
    # The levels the basin term is taken at (a subset of LEVELS). The finest level's features are also the
    # read-out's correlation features; leaving it out keeps the term off what the translation uses.
    heading_basin_levels: tuple[int, ...] = LEVELS
    # The pose optimizer's start moved toward the truth (not in the paper; 0 = off): per sample, a share uniform in
    # [0, this] of the way from where it starts (``SeedConfig.optimizer_start``) to the true translation. The
    # optimizer then also trains from starts nearer the truth across the road than the read-out's, where the view it
    # compares holds the heading (docs/findings.md, "Where the heading is lost: across the road, not along it").
    start_toward_truth: float = 0.0
    # A 2-DoF warm-up (not in the paper; 0 = off): for the first this many steps every prior has the true heading
    # (the translation prior as usual), as the public code's own 2-DoF trainer; from then on +-10 deg. The
    # nearest thing here to the ImageNet start the paper had: the features learn to match before the heading moves.
    warmup_2dof_steps: int = 0
    # How far off its lane's centreline a training truth may lie (uniform, +-m). The test splits keep 0.5 m
    # (the paper's vehicles keep their lane); a model trained on that alone pulls an off-centre truth back
    # towards the centre, a lateral error in closed control, where the truth lies wherever the estimate's
    # error put it. 1.6 m covers a whole lane.
    truth_lateral_m: float = 0.5
    # The share of training priors whose heading is drawn within +-near_heading_deg of the truth rather than
    # +-10 deg (not in the paper; 0 = off). A second serving pass (``SeedConfig.serve_passes``) is told the first
    # pass's heading, within a degree or two of the truth for most queries: the centre of the range, which the
    # uniform +-10 deg draw trains on one sample in five.
    near_heading_share: float = 0.0
    near_heading_deg: float = 2.0
    # The share of training truths drawn near a junction (``localizer.query_splits.sample_poses``: on its interior
    # lanes or within ``near_junction_m`` of a lane's end or start). The uniform draw keeps 10 % of each lane's
    # length off either end, so without it the metres just before and after a junction, where closed
    # control's turns turn a longitudinal error into a lateral one, are never trained.
    near_junction_share: float = 0.0
    near_junction_m: float = 30.0
    # Model selection (0 = off): every ``val_every`` steps the model localises ``val_n`` queries of the split
    # ``val_split`` (a stored split's name or file; the val split's worlds and times are neither training's
    # nor the test splits') with the paper's pipeline; val_log.csv holds each evaluation, and best.pt the
    # weights with the highest score so far, the share of heading < 1 deg plus that of lateral < 1 m.
    val_every: int = 0
    val_n: int = 48
    val_split: str = "val"

    def __post_init__(self) -> None:
        for name, lo in (("steps", 1), ("batch", 1), ("checkpoint_every", 1), ("log_every", 1), ("seed", 0),
                         ("threads", 1), ("run", 1), ("pool", 1), ("warmup_2dof_steps", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or v < lo:
                raise CvloopError(f"{name} {v!r}: an integer >= {lo}")
        if not self.optimizer_lr_scale > 0.0:
            raise CvloopError(f"optimizer_lr_scale {self.optimizer_lr_scale}: a factor > 0")
        if not (self.lr > 0.0 and self.lr_end >= 0.0):  # also false for NaN
            raise CvloopError(f"lr {self.lr} / lr_end {self.lr_end}: a rate > 0 and an end rate >= 0")
        if self.val_every < 0 or self.val_n < 1:
            raise CvloopError(f"val_every {self.val_every} / val_n {self.val_n}: steps >= 0 (0: off), queries >= 1")
        bad = [lv for lv in self.triplet_levels if lv not in LEVELS]
        lo, hi = self.rotation_negative_deg
        if self.rotation_negatives < 0 or self.heading_basin < 0 or not 0 < lo <= hi:
            raise CvloopError(
                f"rotation_negatives {self.rotation_negatives} / heading_basin {self.heading_basin} / "
                f"rotation_negative_deg {list(self.rotation_negative_deg)}: counts >= 0 and 0 < min <= max [deg]"
            )
        if not 0.0 <= self.start_toward_truth <= 1.0:  # also false for NaN
            raise CvloopError(f"start_toward_truth {self.start_toward_truth}: a share of the way in [0, 1]")
        if not self.heading_basin_levels or any(lv not in LEVELS for lv in self.heading_basin_levels):
            raise CvloopError(
                f"heading_basin_levels {list(self.heading_basin_levels)}: one or more of the levels {list(LEVELS)}"
            )
        if not 0.0 <= self.truth_lateral_m <= 5.0:
            raise CvloopError(f"truth_lateral_m {self.truth_lateral_m}: 0..5 m off the lane centreline")
        if not 0.0 <= self.near_junction_share <= 1.0 or self.near_junction_m <= 0.0:
            raise CvloopError(
                f"near_junction_share {self.near_junction_share} / near_junction_m {self.near_junction_m}: "
                "a share 0..1 and metres > 0"
            )
        if not 0.0 <= self.near_heading_share <= 1.0 or not 0.0 < self.near_heading_deg <= PRIOR_ROT_DEG:
            raise CvloopError(
                f"near_heading_share {self.near_heading_share} / near_heading_deg {self.near_heading_deg}: "
                f"a share 0..1 and degrees in (0, {PRIOR_ROT_DEG:g}]"
            )
        _check_train_worlds(self.train_worlds)
        if self.lr_schedule not in ("linear", "step") or not 0.0 < self.lr_drop_frac <= 1.0:
            raise CvloopError(
                f"lr_schedule {self.lr_schedule!r} / lr_drop_frac {self.lr_drop_frac}: 'linear' or "
                "'step', and a fraction of the steps in (0, 1]"
            )
        if self.triplet_at not in ("estimate", "truth"):
            raise CvloopError(f"triplet_at {self.triplet_at!r}: 'estimate' or 'truth'")
        if bad or LEVELS[-1] not in self.triplet_levels:
            raise CvloopError(
                f"triplet_levels {list(self.triplet_levels)}: levels are {list(LEVELS)} and must "
                f"include the read-out level {LEVELS[-1]}"
            )

    @property
    def train_worlds(self) -> tuple[str, ...]:
        """The worlds pairs are drawn from: ``worlds`` then ``extra_worlds``."""
        return tuple(self.worlds) + tuple(self.extra_worlds)


def _check_train_worlds(worlds: tuple[str, ...]) -> None:
    """CvloopError unless every spec parses and none is, or shares a seed with, a world of a split of
    ``HELD_OUT_SPLITS`` (the worlds that choices and the unseen-world figures are made on)."""
    from sim.spec import parse_world_spec

    if not worlds:
        raise CvloopError("worlds / extra_worlds: at least one training world")
    seeds = {parse_world_spec(w).seed: w for split in HELD_OUT_SPLITS for w in SPLIT_WORLDS[split]}
    for w in worlds:
        spec = parse_world_spec(w)
        if spec.seed in seeds:
            raise CvloopError(f"training world {w}: seed {spec.seed} is that of {seeds[spec.seed]}, a world of "
                              f"a held-out split ({', '.join(HELD_OUT_SPLITS)}); train on other seeds")


@dataclass(frozen=True)
class Config:
    model: SeedConfig = CPU
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return {"model": dataclasses.asdict(self.model), "train": dataclasses.asdict(self.train)}


def _typed(cls, table: dict, where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for k, v in table.items():
        if k not in fields:
            raise CvloopError(f"{where}: unknown field {k!r}; known: {sorted(fields)}")
        out[k] = tuple(v) if isinstance(v, list) else v
    return out


def load_config(name_or_path: str) -> Config:
    if name_or_path in ("cpu", "paper"):
        return Config(CPU if name_or_path == "cpu" else PAPER)
    path = Path(name_or_path)
    try:
        table = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CvloopError(f"training config not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CvloopError(f"{path}: not valid TOML ({exc})") from None
    base = PAPER if table.get("model", {}).get("name") == "paper" else CPU
    model = dataclasses.replace(base, **_typed(SeedConfig, table.get("model", {}), f"{path} [model]"))
    train_table = _typed(TrainConfig, table.get("train", {}), f"{path} [train]")
    if train_table.get("init_from") and not Path(train_table["init_from"]).is_absolute():
        train_table["init_from"] = str((path.parent / train_table["init_from"]).resolve())  # relative to the file
    train = TrainConfig(**train_table)
    return Config(model, train)


def init_weights(model: SeedModel, kendall: KendallWeights, path: str | Path, fresh: tuple[str, ...] = ()
                 ) -> list[str]:
    """Load ``path``'s weights into ``model`` and ``kendall`` (``TrainConfig.init_from``), all but those under the
    prefixes ``fresh`` (``TrainConfig.init_fresh``), which keep their initialisation; returns the checkpoint's
    keys that ``model`` has no place for. Only the modules an ablation removes (the cross-view transformer,
    ``attention.*``) may be missing on either side; any other mismatch, or a tensor of another shape, is an
    error naming the file. A model with the fixed image channels (``SeedConfig.image_weight`` > 0) from a
    checkpoint without them: each learned feature head (``*_net.out.*``) has ``IMAGE_CHANNELS`` fewer output
    rows, and starts from the checkpoint's first rows."""
    ckpt = load_checkpoint(path)
    state = {k: v for k, v in ckpt["model"].items() if not k.startswith(tuple(fresh))}
    own = {k: v for k, v in model.state_dict().items() if not k.startswith(tuple(fresh))}
    if model.cfg.image_weight > 0:
        for k in own:
            head = k.split(".")[:2] in (["ground_net", "out"], ["sat_net", "out"])
            if head and k in state and state[k].shape[0] == own[k].shape[0] + IMAGE_CHANNELS:
                state[k] = state[k][: own[k].shape[0]]  # any other difference of shape is the error below
    ablatable = ("attention.",)
    left_over = sorted(k for k in state if k not in own)
    missing = sorted(k for k in own if k not in state)
    bad = [k for k in left_over + missing if not k.startswith(ablatable)]
    bad += [k for k in own if k in state and own[k].shape != state[k].shape]
    if bad:
        raise CvloopError(
            f"init_from {path}: the checkpoint does not fit this model ({len(bad)} weights, e.g. {bad[0]!r})"
        )
    model.load_state_dict({k: v for k, v in state.items() if k in own}, strict=False)
    kendall.load_state_dict(ckpt["kendall"], strict=True)
    return left_over


def rank_share(tc: TrainConfig, world_size: int, local_world_size: int) -> tuple[int, int]:
    """(samples a step, torch threads) of one of ``world_size`` DDP ranks, ``local_world_size`` of them on its
    machine: ``batch`` is the step's over all ranks and ``threads`` the machine's, so that a recipe takes the same
    steps on one process or several (docs/findings.md, "Two DDP processes on the two cores")."""
    if tc.batch % world_size:
        raise CvloopError(f"batch {tc.batch}: not a multiple of the {world_size} DDP ranks")
    return tc.batch // world_size, max(1, tc.threads // max(1, local_world_size))


def train(cfg: Config, out: Path, resume: bool = False, progress: bool = True, until: int | None = None,
          device: str | None = None):
    """Train (up to step ``until`` if given, e.g. to time-box a session) on ``device`` (``torch_device``'s name;
    under DDP, a CUDA device's index is the process's LOCAL_RANK); returns (last log row, model).

    DDP when WORLD_SIZE > 1 (launched by torchrun): NCCL on CUDA, gloo on the CPU. An interrupt saves a
    checkpoint before it propagates.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    dev = torch_device(device)
    if dev.type == "cuda" and world_size > 1:
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    if world_size > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    tc = cfg.train
    ckpt_path = out / "checkpoint.pt"
    model, kendall, optim, gen, step = _start(cfg, ckpt_path, resume, rank, world_size, dev)
    net = model
    if world_size > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)
    R_cv, t_vc = camera_matrices(frames.CameraMount(), device=dev)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    log = out / "train_log.csv"
    if rank == 0:
        _open_log(log, _log_columns(tc), step)
    val = Validation(cfg, out, step) if tc.val_every and rank == 0 else None
    bar = tqdm(total=tc.steps, initial=step, disable=not progress or rank != 0, desc="train", unit="step")
    row = {}
    t0 = time.perf_counter()
    n_seen = 0
    last = min(tc.steps, until) if until is not None else tc.steps
    with _StopBetweenSteps() as stop:
        try:
            while step < last:
                step, row, n_seen = _step(net, model, kendall, optim, gen, cfg, step, R_cv, t_vc, world_size, rank,
                                          log, ckpt_path, t0, n_seen, row)
                bar.update(1)
                if val is not None and step % tc.val_every == 0:
                    val.run(model, step, R_cv, t_vc, kendall, optim, gen)
                if stop.requested:
                    raise KeyboardInterrupt
        except KeyboardInterrupt:
            if rank == 0:
                save_checkpoint(ckpt_path, model, kendall, optim, step, cfg, gen.state())
            raise
    if rank == 0:
        save_checkpoint(ckpt_path, model, kendall, optim, step, cfg, gen.state())
    bar.close()
    return row, model


def trainable(cfg: Config, dev: torch.device, init: bool = True):
    """(model, Kendall weights, Adam) on ``dev``: from ``init_from`` when the config names it and ``init``, else
    at random (the torch seed's draws)."""
    model, kendall = SeedModel(cfg.model), KendallWeights()
    if init and cfg.train.init_from:
        init_weights(model, kendall, cfg.train.init_from, cfg.train.init_fresh)
    model.to(dev)
    kendall.to(dev)
    only = cfg.train.train_only
    if only:
        names = [n for n, _ in model.named_parameters()]
        unmatched = [pre for pre in only if not any(n.startswith(pre) for n in names)]
        if unmatched:
            raise CvloopError(f"train_only {list(only)}: {unmatched} name no weights of this model "
                              "(module prefixes such as 'optimizers.2.')")
        for n, p in model.named_parameters():
            p.requires_grad_(n.startswith(tuple(only)))
        for p in kendall.parameters():
            p.requires_grad_(False)
    trains = lambda ps: [p for p in ps if p.requires_grad]  # noqa: E731
    scale = cfg.train.optimizer_lr_scale
    if scale == 1.0:  # one group (the layout of runs that predate the scale, so that they resume)
        return model, kendall, torch.optim.Adam(trains([*model.parameters(), *kendall.parameters()]), lr=cfg.train.lr)
    opt = list(model.optimizers.parameters())
    ids = {id(p) for p in opt}
    rest = [p for p in model.parameters() if id(p) not in ids] + list(kendall.parameters())
    groups = [{"params": trains(rest), "scale": 1.0},
              {"params": trains(opt), "scale": scale, "lr": cfg.train.lr * scale}]
    return model, kendall, torch.optim.Adam([g for g in groups if g["params"]], lr=cfg.train.lr)


def _start(cfg: Config, ckpt_path: Path, resume: bool, rank: int, world_size: int, dev: torch.device):
    """The model, Kendall weights (on ``dev``), optimiser and pair stream a run starts from, seeded from the
    config, and the step it starts at: step 0 (from ``init_from`` when set) or, with ``resume``, the
    checkpoint's."""
    from localizer.data import PairGenerator

    tc = cfg.train
    torch.manual_seed(tc.seed)
    _, threads = rank_share(tc, world_size, int(os.environ.get("LOCAL_WORLD_SIZE", world_size)))
    torch.set_num_threads(threads)
    if world_size > 1:  # the renderer's (pair generation) threads shared alike
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    model, kendall, optim = trainable(cfg, dev, init=not resume)
    step = 0
    gen = PairGenerator(
        cfg.model,
        list(tc.train_worlds),
        seed=tc.seed * 1000 + rank,
        rot_deg=PRIOR_ROT_DEG,
        run=tc.run,
        pool=tc.pool,
        lateral_m=tc.truth_lateral_m,
        junction_share=tc.near_junction_share,
        junction_m=tc.near_junction_m,
        rot_near_share=tc.near_heading_share,
        rot_near_deg=tc.near_heading_deg,
    )
    if resume:
        ckpt = load_checkpoint(ckpt_path)
        model.load_state_dict(ckpt["model"], strict=True)
        kendall.load_state_dict(ckpt["kendall"], strict=True)
        optim.load_state_dict(ckpt["optim"])
        step = int(ckpt["step"])
        if ckpt.get("data") and world_size == 1:
            gen.restore(ckpt["data"])  # the same sample stream as an uninterrupted run
    return model, kendall, optim, gen, step


class _StopBetweenSteps:
    """SIGINT, SIGTERM and SIGHUP (a scheduler's or `kill`'s stop; background jobs do not receive SIGINT) only
    mark a stop, which the loop takes after the step in flight: the checkpoint then holds a whole step
    (its weights, optimiser moments, data stream and step number agree), never one cut in the middle of
    a step. A second signal stops at once (a KeyboardInterrupt from wherever the step is). Outside the
    main thread (no signal handlers there) it does nothing."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def basin_probe(b, n: int, deg: tuple[float, float], gen: torch.Generator, levels: tuple[int, ...] = LEVELS) -> tuple:
    """(yaws [B, 2 n]: ``n`` wrong headings, then each one's half-way to the true heading, t [B, 2] the true
    translation, the ``levels`` the term is taken at); see ``TrainConfig.heading_basin``."""
    yaw_true = b.yaw0 + torch.deg2rad(b.target[:, 0])
    off = torch.deg2rad(_heading_offsets(yaw_true.shape[0], n, deg, gen)).to(yaw_true.device)
    return torch.cat([yaw_true[:, None] + off, yaw_true[:, None] + 0.5 * off], dim=1), b.target[:, 1:], levels


def _heading_offsets(B: int, n: int, deg: tuple[float, float], gen: torch.Generator) -> torch.Tensor:
    """[B, n] heading offsets [deg]: magnitudes uniform in ``deg``, random signs (drawn from ``gen`` in that
    order)."""
    mag = deg[0] + (deg[1] - deg[0]) * torch.rand(B, n, generator=gen)
    return mag * (torch.randint(0, 2, (B, n), generator=gen) * 2 - 1)  # on the CPU, as its generator


def rotation_probe(b, n: int, deg: tuple[float, float], gen: torch.Generator) -> tuple:
    """(yaws [B, 1 + n] (the true yaw first, then ``n`` wrong ones), t [B, 2] the true translation)."""
    yaw_true = b.yaw0 + torch.deg2rad(b.target[:, 0])
    wrong = yaw_true[:, None] + torch.deg2rad(_heading_offsets(yaw_true.shape[0], n, deg, gen)).to(yaw_true.device)
    return torch.cat([yaw_true[:, None], wrong], dim=1), b.target[:, 1:]


class Validation:
    """Model selection on a stored split (``TrainConfig.val_every``): the split's pairs rendered once, each
    evaluation appended to ``val_log.csv``, the best weights so far in ``best.pt`` (``best.json``: its step,
    score and figures; read back on ``--resume``) and the run's ``curves.png`` (:mod:`localizer.curves`)
    redrawn. A run resumed at ``step`` drops the rows of evaluations after it (an interrupted run's, which the
    resumed run evaluates again)."""

    COLUMNS = ("step", "score", "heading_within_1deg", "lateral_within_1m", "longitudinal_within_1m",
               "heading_median_deg", "lateral_median_m", "longitudinal_median_m")

    def __init__(self, cfg: Config, out: Path, step: int = 0) -> None:
        from localizer.data import split_pairs
        from localizer.query_splits import load_split

        self.cfg, self.out = cfg, out
        self.pairs = split_pairs(cfg.model, load_split(cfg.train.val_split), cfg.train.val_n)
        self.log = out / "val_log.csv"
        if not self.log.exists():
            self.log.write_text(",".join(self.COLUMNS) + "\n")
        _drop_rows_after(self.log, step)
        best = out / "best.json"
        self.best = json.loads(best.read_text())["score"] if best.exists() and step > 0 else float("-inf")

    def run(self, model, step: int, R_cv, t_vc, kendall, optim, gen) -> dict:
        from localizer.overfit import evaluate

        r = {"step": step, **evaluate(model, self.pairs, R_cv, t_vc)}
        # rounded so that equal shares tie exactly (a tie keeps the earlier step), whatever order they are summed in
        r["score"] = round(r["heading_within_1deg"] + r["lateral_within_1m"], 6)
        with self.log.open("a") as fh:
            fh.write(",".join(f"{r[k]:.6g}" for k in self.COLUMNS) + "\n")
        if r["score"] > self.best:
            self.best = r["score"]
            save_checkpoint(self.out / "best.pt", model, kendall, optim, step, self.cfg, gen.state())
            (self.out / "best.json").write_text(json.dumps({**r, "n": len(self.pairs.yaw0),
                                                            "split": self.cfg.train.val_split}, indent=2))
        plot_runs([self.out], self.out / "curves.png")
        return r


def recipe_step(net, kendall, optim, b, R_cv, t_vc, tc: TrainConfig, g_rot: torch.Generator,
                g_basin: torch.Generator):
    """One optimisation step of the recipe ``tc`` on batch ``b``: its rotation-negative and heading-basin inputs
    (where it has them) drawn from ``g_rot`` and ``g_basin`` (the start's shares toward the truth from ``g_basin``
    after the basin's draws), then :func:`optimise` with its triplet levels and heading; returns what that returns.
    Training, the overfit check and ``cvloop bench`` all step through it."""
    probe = rotation_probe(b, tc.rotation_negatives, tc.rotation_negative_deg, g_rot) if tc.rotation_negatives else None
    basin = (basin_probe(b, tc.heading_basin, tc.rotation_negative_deg, g_basin, tc.heading_basin_levels)
             if tc.heading_basin else None)
    pull = start_pull(b, tc.start_toward_truth, g_basin) if tc.start_toward_truth else None
    return optimise(net, kendall, optim, b, R_cv, t_vc, tc.triplet_levels, tc.triplet_at, probe, basin, pull)


def start_pull(b, share: float, gen: torch.Generator) -> tuple:
    """(shares [B] uniform in [0, ``share``], t [B, 2] the true translation): the pose optimizer's start moved that
    share of the way to the truth (``TrainConfig.start_toward_truth``)."""
    u = share * torch.rand(b.target.shape[0], generator=gen)  # on the CPU, as its generator
    return u.to(b.target.device, b.target.dtype), b.target[:, 1:]


def optimise(
    net,
    kendall,
    optim,
    b,
    R_cv,
    t_vc,
    triplet_levels: tuple[int, ...] = TrainConfig.triplet_levels,
    triplet_at: str = "estimate",
    probe: tuple | None = None,
    basin: tuple | None = None,
    pull: tuple | None = None,
):
    """Forward, the seed losses with Kendall weights, backward and one optimiser step on batch ``b``;
    returns (loss, pose L1, correlation loss, {level: triplet, "rot": the rotation term, "basin": the basin
    term}). The triplet's correlation is computed at the optimizer's yaw or, with ``triplet_at="truth"``, at
    the true one; ``probe`` (from :func:`rotation_probe`) adds the rotation-negative term and ``basin`` (from
    :func:`basin_probe`) the heading-basin term and ``pull`` (from :func:`start_pull`) moves the pose optimizer's start
    toward the truth (``TrainConfig``)."""
    model = getattr(net, "module", net)  # DDP wraps the model
    aux = tuple(lv for lv in triplet_levels if lv != LEVELS[-1])
    score_yaw = b.yaw0 + torch.deg2rad(b.target[:, 0]) if triplet_at == "truth" else None
    outp = net(b.ground, b.sat, b.K, R_cv, t_vc, b.yaw0, aux_levels=aux, score_yaw=score_yaw, probe=probe,
               basin=basin, start_pull=pull)
    scores = {**outp["level_scores"], LEVELS[-1]: outp["scores"]}
    per_level = {
        lv: triplet(scores[lv], truth_uv(b.target[:, 1:], model.cfg.sat_m_per_px * lv, model.search_radius(lv)))
        for lv in triplet_levels
    }
    lp = pose_l1(outp["poses"], b.target)
    lt = torch.stack(list(per_level.values())).mean()
    if probe is not None:
        cos = outp["probe"]
        rot = torch.stack([F.softplus(10.0 * (cos[lv][:, 1:] - cos[lv][:, :1])).mean() for lv in triplet_levels]).mean()
        lt = lt + rot
        per_level = {**per_level, "rot": rot}
    if basin is not None:
        n = basin[0].shape[1] // 2
        cos = outp["basin"]
        term = torch.stack([F.softplus(10.0 * (c[:, :n] - c[:, n:])).mean() for c in cos.values()]).mean()
        lt = lt + term
        per_level = {**per_level, "basin": term}
    loss = kendall(lp, lt)
    optim.zero_grad()
    loss.backward()
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        # DDP averages the model's gradients alone; the Kendall weights' are averaged here, so that every rank
        # keeps the same weights and the step is the one of the ranks' batches taken together.
        for p in kendall.parameters():
            if p.grad is not None:
                torch.distributed.all_reduce(p.grad)
                p.grad /= torch.distributed.get_world_size()
    optim.step()
    return loss, lp, lt, per_level


def learning_rate(tc: TrainConfig, step: int) -> float:
    """The learning rate of step ``step`` (0-based) under ``tc.lr_schedule``."""
    if tc.lr_schedule == "step":
        return tc.lr if step < tc.lr_drop_frac * tc.steps else tc.lr_end
    return tc.lr + (tc.lr_end - tc.lr) * step / max(1, tc.steps - 1)


def _log_columns(tc: TrainConfig) -> list[str]:
    rot = (["triplet_rot"] if tc.rotation_negatives else []) + (["triplet_basin"] if tc.heading_basin else [])
    return [
        "step",
        "loss",
        "pose_l1",
        "triplet",
        *[f"triplet_{lv}" for lv in tc.triplet_levels],
        *rot,
        "lr",
        "samples_per_s",
        "wall_s",
    ]


def _open_log(log: Path, columns: list[str], step: int = 0) -> None:
    """Start ``log`` with a header, or keep appending to it when its header is the same, its rows after ``step``
    (the step a run resumes at; an interrupted run's rows past its last checkpoint) dropped so that no step is
    logged twice; a log with other columns (an older run's, resumed with another configuration) is kept beside as
    ``train_log.<k>.csv``."""
    header = ",".join(columns)
    if log.exists():
        first = log.read_text().split("\n", 1)[0]
        if first == header:
            _drop_rows_after(log, step)
            return
        k = 1
        while log.with_name(f"train_log.{k}.csv").exists():
            k += 1
        log.replace(log.with_name(f"train_log.{k}.csv"))
    log.write_text(header + "\n")


def _drop_rows_after(log: Path, step: int) -> None:
    """Rewrite the CSV ``log`` (first column the step) without its rows of steps after ``step``, atomically."""
    lines = log.read_text().splitlines()
    keep = lines[:1] + [ln for ln in lines[1:] if ln and int(float(ln.split(",", 1)[0])) <= step]
    if len(keep) != len(lines):
        tmp = log.with_suffix(".tmp")
        tmp.write_text("\n".join(keep) + "\n")
        tmp.replace(log)


def _step(net, model, kendall, optim, gen, cfg, step, R_cv, t_vc, world_size, rank, log, ckpt_path, t0, n_seen, row):
    """One optimisation step (+ its log row and periodic checkpoint)."""
    tc = cfg.train
    # The same draws with a prior heading of 0 or not: a resumed run draws what an uninterrupted one would.
    gen.rot_deg = 0.0 if step < tc.warmup_2dof_steps else PRIOR_ROT_DEG
    n, _ = rank_share(tc, world_size, 1)
    b = gen.batch(n).to(kendall.log_var.device)
    lr = learning_rate(tc, step)
    for g in optim.param_groups:
        g["lr"] = lr * g.get("scale", 1.0)
    # The terms' headings drawn from (seed, step, rank) alone: a resumed run draws what an uninterrupted one would.
    g_rot = torch.Generator().manual_seed((tc.seed * 1_000_003 + step) * 64 + rank)
    g_basin = torch.Generator().manual_seed((tc.seed * 1_000_003 + step) * 64 + 32 + rank)
    loss, lp, lt, per_level = recipe_step(net, kendall, optim, b, R_cv, t_vc, tc, g_rot, g_basin)
    step += 1
    n_seen += n
    if rank == 0 and (step % tc.log_every == 0 or step == tc.steps):
        el = time.perf_counter() - t0
        row = {
            "step": step,
            "loss": float(loss.detach()),
            "pose_l1": float(lp.detach()),
            "triplet": float(lt.detach()),
            **{f"triplet_{lv}": float(v.detach()) for lv, v in per_level.items()},
            "lr": lr,
            "samples_per_s": n_seen * world_size / el,
            "wall_s": el,
        }
        with log.open("a") as fh:
            fh.write(",".join(f"{row[k]:.6g}" for k in _log_columns(tc)) + "\n")
    if rank == 0 and step % tc.checkpoint_every == 0:
        save_checkpoint(ckpt_path, model, kendall, optim, step, cfg, gen.state())
    return step, row, n_seen


def train_command(args) -> int:
    cfg = load_config(args.config)
    out = Path(args.out)
    if getattr(args, "overfit", None) is not None:
        from localizer.overfit import overfit

        r = overfit(cfg, args.overfit, out, minutes=args.minutes, progress=not args.quiet,
                    shift_m=args.overfit_shift_m, rot_deg=args.overfit_rot_deg, device=args.device)
        print(
            f"overfit {args.overfit} pairs, step {r['step']} ({r['wall_s'] / 60:.1f} min): heading < 1 deg "
            f"{r['heading_within_1deg']:.1f} %, lateral < 1 m {r['lateral_within_1m']:.1f} %, longitudinal < 1 m "
            f"{r['longitudinal_within_1m']:.1f} % -> {'reached' if r['reached'] else 'NOT reached'} "
            f"({r['target_share']:g} % on both); {out / 'overfit.csv'}"
        )
        return 0
    if args.resume and not (out / "checkpoint.pt").exists():
        raise CvloopError(f"--resume: no checkpoint in {out}")
    row, _ = train(cfg, out, resume=args.resume, progress=not args.quiet, until=args.until, device=args.device)
    if row:
        print(
            f"step {row['step']}: loss {row['loss']:.4f} ({row['samples_per_s']:.2f} samples/s); "
            f"checkpoint {out / 'checkpoint.pt'}"
        )
    return 0


