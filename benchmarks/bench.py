"""``cvloop bench``: speed of the renderer, the env step and the localizers -> ``speed.json``.

Medians over repeated calls in one process, on ``--threads`` threads (numba and OpenCV; default 1,
one core). ``env_steps_per_s`` renders the ground image and the tile at every step.
"""

from __future__ import annotations

import json
import time
import numpy as np

from benchmarks.render import out_dir


def _set_threads(n: int) -> None:
    import cv2
    import numba

    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    cv2.setNumThreads(n)


def env_steps_per_s(scenario: str, world: str | None, steps: int) -> float:
    from sim.env import CrossViewLoopEnv

    env = CrossViewLoopEnv(scenario, world=world, images="always")
    env.reset(seed=0)
    action = np.zeros(4, np.float32)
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


def localizer_ms(scenario: str, world: str | None, names, n: int) -> dict[str, float]:
    """Median ms per fix of each localizer, on queries of a driven episode."""
    from benchmarks.run import _query
    from localizer.registry import make_localizer
    from sim.env import CrossViewLoopEnv

    env = CrossViewLoopEnv(scenario, world=world, images="on_fix")
    obs, info = env.reset(seed=0)
    queries = []
    while len(queries) < n:
        if obs["fix_due"]:
            queries.append(_query(env, obs, info))
        obs, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        if term or trunc:
            obs, info = env.reset(seed=len(queries) + 1)
    env.close()
    out = {}
    for name in names:
        loc = make_localizer(name)
        loc.localize(queries[0])
        ts = []
        for q in queries:
            t0 = time.perf_counter()
            loc.localize(q)
            ts.append((time.perf_counter() - t0) * 1000.0)
        out[name] = round(float(np.median(ts)), 2)
    return out


def bench_command(args) -> int:
    from benchmarks.machine import machine
    from benchmarks.sim_bench import bench_sensors
    from localizer.registry import NAMES

    out = out_dir(args.out)
    _set_threads(args.threads)
    sensors = bench_sensors(args.world or "grid:seed=1", args.n)
    result = {
        "cpu": machine()["cpu"], "threads": args.threads, "machine": machine(),
        "render_ground_ms": sensors["ground_default_ms"], "render_ground_paper_ms": sensors["ground_paper_ms"],
        "render_tile_ms": sensors["tile_default_ms"], "render_tile_paper_ms": sensors["tile_paper_ms"],
        "sumo_steps_per_s": sensors["sumo_steps_per_s_with_traffic"],
        "env_steps_per_s": round(env_steps_per_s(args.scenario, args.world, args.n * 3), 1),
        "localizer_ms": localizer_ms(args.scenario, args.world, NAMES, max(10, args.n // 5)),
        "train_samples_per_s": None,  # no trainable localizer yet
    }
    (out / "speed.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return 0
