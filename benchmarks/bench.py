"""``cvloop bench``: speed of the renderer, the env step and the localizers -> ``speed.json``.

Medians over repeated calls in one process, on ``--threads`` threads (numba, OpenCV and torch;
default 1, one core). ``env_steps_per_s`` renders the ground image and the tile at every step;
``localizer_ms`` covers the baselines and every model localizer with a shipped checkpoint (and
``lm``); ``train_samples_per_s`` is the training throughput of the recipe ``--config`` (``cpu``, ``paper`` or a
training TOML file; default ``cpu``, the default CPU configuration; ``--train-procs`` N: N DDP processes sharing its
batch and the threads); ``model_query`` is the serving time by part
and the peak memory of the seed model in that configuration, random weights (``--model-only``: those two
alone).
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from benchmarks.render import out_dir

MODEL_WORLD = "grid:seed=5,blocks=2,block_m=100"  # the small world the model timings draw their pairs on


def _set_threads(n: int) -> None:
    import cv2
    import numba
    import torch

    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    cv2.setNumThreads(n)
    torch.set_num_threads(n)


def env_steps_per_s(scenario: str, world: str | None, steps: int) -> float:
    from scenarios import load_scenario
    from sim.env import CrossViewLoopEnv

    env = CrossViewLoopEnv(load_scenario(scenario).with_world(world), images="always")
    env.reset(seed=0)
    action = env.make_action(np.zeros(4, np.float32))
    env.step(action)
    t0, n = time.perf_counter(), 0
    while n < steps:
        _, _, term, trunc, _ = env.step(action)
        n += 1
        if term or trunc:
            env.reset(seed=n)
    rate = n / (time.perf_counter() - t0)
    env.close()
    return rate


def _model_localizers() -> list[str]:
    """The model-based localizers whose shipped checkpoints exist (and lm and seed+classical on the seed's)."""
    from localizer.registry import CHECKPOINT_DIR, SHIPPED

    have = [name for name, f in SHIPPED.items() if (CHECKPOINT_DIR / f).exists()]
    return have + (["lm", "seed+classical"] if "seed" in have else [])


def localizer_ms(scenario: str, world: str | None, names, n: int) -> dict[str, float]:
    """Median ms per fix of each localizer, on queries of a driven episode."""
    from localizer.base import ask
    from localizer.registry import make_localizer
    from scenarios import load_scenario
    from sim.loop import LoopCore

    core = LoopCore(load_scenario(scenario).with_world(world), images="on_fix")
    obs, info = core.reset(np.random.default_rng(0))
    queries = []  # (query, the truth when it was asked: for the oracle)
    while len(queries) < n:
        if obs.fix_due:
            queries.append((core.query(obs), info.truth))
        obs, info, done = core.step(None)
        if done:
            obs, info = core.reset(np.random.default_rng(len(queries) + 1))
    core.close()
    out = {}
    for name in names:
        loc = make_localizer(name)
        ask(loc, *queries[0])
        ts = []
        for q, truth in queries:
            t0 = time.perf_counter()
            ask(loc, q, truth)
            ts.append((time.perf_counter() - t0) * 1000.0)
        out[name] = round(float(np.median(ts)), 2)
    return out


def train_samples_per_s(threads: int, config: str = "cpu", steps: int = 6, procs: int = 1) -> float:
    """Training throughput [samples/s] of the recipe ``config`` (``cpu``, ``paper`` or a training TOML file):
    pair generation (rendering) plus the recipe's whole step (:func:`localizer.train.recipe_step`: its triplet
    levels and heading, its rotation-negative and heading-basin terms, Adam at its rate groups) at its batch
    size, random weights, on a small world (its build and the first step excluded). ``procs`` > 1: as many DDP
    processes on gloo sharing the batch and the ``threads`` (:func:`localizer.train.rank_share`)."""
    if procs <= 1:
        return _train_rate(0, 1, threads, config, steps)
    from localizer.train import load_config, rank_share

    rank_share(load_config(config).train, procs, procs)  # a batch the processes cannot share: said here, not in each
    import socket
    import tempfile
    from pathlib import Path

    import torch.multiprocessing as mp

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rate.json"
        mp.spawn(_train_rank, args=(procs, port, threads, config, steps, str(path)), nprocs=procs, join=True)
        return float(json.loads(path.read_text()))


def _train_rank(rank: int, procs: int, port: int, threads: int, config: str, steps: int, path: str) -> None:
    """One DDP rank of :func:`train_samples_per_s`; rank 0 writes the rate to ``path``."""
    import os

    import torch

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=procs)
    try:
        rate = _train_rate(rank, procs, threads, config, steps)
        if rank == 0:
            with open(path, "w") as fh:
                json.dump(rate, fh)
    finally:
        torch.distributed.destroy_process_group()


def _train_rate(rank: int, procs: int, threads: int, config: str, steps: int) -> float:
    import torch

    import frames
    from localizer.data import PairGenerator
    from localizer.projection import camera_matrices
    from localizer.train import load_config, rank_share, recipe_step, trainable

    cfg = load_config(config)
    tc = cfg.train
    n, per_rank = rank_share(dataclasses.replace(tc, threads=threads), procs, procs)
    _set_threads(per_rank)
    torch.manual_seed(0)
    model, kendall, optim = trainable(cfg, torch.device("cpu"), init=False)
    net = torch.nn.parallel.DistributedDataParallel(model) if procs > 1 else model
    gen = PairGenerator(cfg.model, [MODEL_WORLD], seed=rank, run=1000)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    g = torch.Generator().manual_seed(rank)

    recipe_step(net, kendall, optim, gen.batch(n), R_cv, t_vc, tc, g, g)
    if procs > 1:
        torch.distributed.barrier()
    t0 = time.perf_counter()
    for _ in range(steps):
        recipe_step(net, kendall, optim, gen.batch(n), R_cv, t_vc, tc, g, g)
    if procs > 1:
        torch.distributed.barrier()
    return n * procs * steps / (time.perf_counter() - t0)


def _profile_queries(config: str, threads: int, n: int, inputs: dict) -> dict:
    """In a fresh process: the seed model of ``config`` (random weights, seed 0) on one query ``n`` + 1 times
    (the first a warm-up, not counted); medians [ms] of the whole forward and of its parts, and the process's
    peak resident memory [MB]."""
    import resource

    import torch

    from localizer.model import LEVELS, SeedModel
    from localizer.train import load_config

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = SeedModel(load_config(config).model).eval()
    g, s, K, yaw0, R_cv, t_vc = (inputs[k] for k in ("ground", "sat", "K", "yaw0", "R_cv", "t_vc"))
    S = s.shape[-1]
    parts: dict[str, list[float]] = {"backbones": [], "pose_optimizer": [], "readout": [], "query": []}
    with torch.no_grad():
        for i in range(n + 1):
            t0 = time.perf_counter()
            fg, (fs, us) = model.ground_net(g), model.sat_net(s)
            t1 = time.perf_counter()
            syn0 = model.start_synthesis(fg, K, R_cv, t_vc, yaw0, S)
            t_start = model.start_translation(fg, fs, us, K, R_cv, t_vc, yaw0, None, S, syn0)
            restart = model.round_restart(fg, fs, us, K, R_cv, t_vc, None, S)
            yaw, _ = model.optimize_pose(*model.optimizer_inputs(fg, fs, g, s), K, R_cv, t_vc, yaw0, S, t_start, syn0,
                                         restart)
            t2 = time.perf_counter()
            scores = model.level_scores(fg, fs, us, K, R_cv, t_vc, yaw, None, S, (LEVELS[-1],))[LEVELS[-1]]
            model.readout_translation(scores)
            t3 = time.perf_counter()
            if i:
                for k, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                    parts[k].append(1000.0 * dt)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"config": config, "threads": threads, "queries": n,
            **{f"{k}_ms": round(float(np.median(v)), 1) for k, v in parts.items()}, "peak_rss_mb": round(peak_mb, 1)}


def model_query_profile(config: str, threads: int, n: int = 3, world: str = MODEL_WORLD) -> dict:
    """Serving time and memory of the seed model in configuration ``config`` (``cpu``, ``paper`` or a TOML
    file) with random weights: one real query of ``world`` at that configuration's input sizes, made here and
    localised in a fresh process (so that its peak memory is the model's and torch's alone), batch 1, on
    ``threads`` threads. The parts: both backbones, the pose optimizer's updates (and its start, a read-out at
    the prior's heading with ``optimizer_start = "readout"``, and each later round's with ``round_readout``), the
    translation read-out (synthesis at the final yaw, the correlation and its peak)."""
    import multiprocessing as mp

    import frames
    from localizer.data import PairGenerator
    from localizer.projection import camera_matrices
    from localizer.train import load_config

    cfg = load_config(config).model
    b = PairGenerator(cfg, [world], seed=0, run=1).batch(1)
    R_cv, t_vc = camera_matrices(frames.CameraMount())
    inputs = {"ground": b.ground, "sat": b.sat, "K": b.K, "yaw0": b.yaw0, "R_cv": R_cv, "t_vc": t_vc}
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_profile_queries, (config, threads, n, inputs))


def bench_command(args) -> int:
    from benchmarks.machine import machine
    from benchmarks.sim_bench import bench_sensors
    from localizer.registry import NAMES

    out = out_dir(args.out)
    _set_threads(args.threads)
    profile = model_query_profile(args.config, args.threads, args.queries)
    if args.model_only:
        result = {"cpu": machine()["cpu"], "threads": args.threads, "machine": machine(), "model_query": profile,
                  "train_samples_per_s": round(train_samples_per_s(args.threads, args.config, args.train_steps,
                                                                    args.train_procs), 2)}
        return _write(out, result, [], args)
    sensors = bench_sensors(args.world or "grid:seed=1", args.n)
    result = {
        "cpu": machine()["cpu"], "threads": args.threads, "machine": machine(),
        "render_ground_ms": sensors["ground_default_ms"], "render_ground_paper_ms": sensors["ground_paper_ms"],
        "render_tile_ms": sensors["tile_default_ms"], "render_tile_paper_ms": sensors["tile_paper_ms"],
        "sumo_steps_per_s": sensors["sumo_steps_per_s_with_traffic"],
        "env_steps_per_s": round(env_steps_per_s(args.scenario, args.world, args.n * 3), 1),
        "localizer_ms": localizer_ms(args.scenario, args.world, [*NAMES, *_model_localizers()], max(10, args.n // 5)),
        "train_samples_per_s": round(train_samples_per_s(args.threads, args.config, args.train_steps,
                                                         args.train_procs), 2),
        "model_query": profile,
    }
    return _write(out, result, list(result["localizer_ms"]), args)


def _write(out, result: dict, localizers: list[str], args) -> int:
    """speed.json with its schema version and provenance, printed too."""
    from benchmarks.provenance import SCHEMA_VERSION, provenance, write_json

    result = {"schema_version": SCHEMA_VERSION, **result,
              "provenance": provenance(localizers, world=args.world, scenario_name=args.scenario)}
    write_json(out / "speed.json", result)
    print(json.dumps(result, indent=2))
    return 0
