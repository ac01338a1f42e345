"""Speed and memory of the simulator: renderer, world build, SUMO. ``python -m benchmarks.sim_bench``.

Figures are medians over repeated calls in one process (the world build and its peak memory are
measured in a fresh child process per world). Writes ``sim_speed.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ONE_KM2 = "grid:seed=1,blocks=8,block_m=120"  # about 1.04 x 1.04 km of world


def _median_ms(fn, n: int) -> float:
    fn()  # warm-up (numba compile, caches)
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1000.0)


def bench_build(spec: str) -> dict:
    """World build (network + dressing), then the sensors' one-off bakes; peak RSS of this process."""
    from sim.sensors import GroundCamera, SatelliteCamera
    from sim.world import build_world

    t0 = time.perf_counter()
    world = build_world(spec)
    t_world = time.perf_counter() - t0
    rss_world = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t0 = time.perf_counter()
    SatelliteCamera(world)
    t_sat = time.perf_counter() - t0
    t0 = time.perf_counter()
    GroundCamera(world)
    t_ground = time.perf_counter() - t0
    w, h = world.size_m
    return {"spec": spec, "area_km2": round(w * h / 1e6, 3), "world_build_s": round(t_world, 2),
            "peak_rss_after_build_mb": round(rss_world), "satellite_bake_s": round(t_sat, 2),
            "ground_texture_bake_s": round(t_ground, 2),
            "peak_rss_with_both_sensors_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0),
            **{k: world.stats[k] for k in ("buildings", "trees", "poles", "parked_cars")}}


def bench_sensors(spec: str, n: int) -> dict:
    import frames
    from sim.sensors import GroundCamera, SatelliteCamera
    from sim.traffic import TrafficSim, plan_route
    from sim.world import build_world

    world = build_world(spec)
    route = plan_route(world.network, 2000.0, np.random.default_rng(0))
    sat = SatelliteCamera(world)
    cams = {"default": GroundCamera(world, frames.Intrinsics.kitti_like()),
            "paper": GroundCamera(world, frames.Intrinsics.paper())}
    poses = []
    with TrafficSim(world.network, route, seed=0, density=6.0) as sim:
        steps, t0 = 0, time.perf_counter()
        while steps < 3000 and sim.step():
            steps += 1
            if steps % 30 == 0:
                e = sim.ego()
                poses.append((e.xy, e.yaw_rad, sim.traffic_around()))
        sumo_steps_per_s = steps / (time.perf_counter() - t0)
        n_vehicles = sim.n_background
    rng = np.random.default_rng(0)
    out = {"spec": spec, "frames": n, "sumo_steps_per_s_with_traffic": round(sumo_steps_per_s, 1),
           "sumo_background_vehicles": n_vehicles, "sumo_step_length_s": 0.1}
    for name, cam in cams.items():
        i = iter(range(10**9))

        def one(cam=cam, i=i):
            xy, yaw, traffic = poses[next(i) % len(poses)]
            cam.render(xy, yaw, traffic=traffic, rng=rng)

        out[f"ground_{name}_ms"] = round(_median_ms(one, n), 2)
        out[f"ground_{name}_size"] = f"{cam.K.height}x{cam.K.width}"
    for name, (px, mpp) in {"default": (512, 0.2), "paper": (512, 0.1958)}.items():
        j = iter(range(10**9))

        def tile(px=px, mpp=mpp, j=j):
            xy, yaw, _ = poses[next(j) % len(poses)]
            sat.tile(xy, px, mpp)

        out[f"tile_{name}_ms"] = round(_median_ms(tile, n), 3)
        out[f"tile_{name}"] = f"{px}x{px} at {mpp} m/px"
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/bench")
    p.add_argument("--n", type=int, default=100, help="repetitions per timing")
    p.add_argument("--world", default="grid:seed=1", help="world for the renderer and SUMO timings")
    p.add_argument("--build-world", default=ONE_KM2, help="world whose build time and memory are measured")
    p.add_argument("--part", choices=["all", "build"], default="all")
    args = p.parse_args(argv)
    if args.part == "build":
        print(json.dumps(bench_build(args.build_world)))
        return 0
    import numba

    from benchmarks.machine import machine

    numba_threads = numba.get_num_threads()
    child = subprocess.run([sys.executable, "-m", "benchmarks.sim_bench", "--part", "build", "--build-world",
                            args.build_world], capture_output=True, text=True, check=True)
    result = {"machine": machine(), "numba_threads": numba_threads,
              "build": json.loads(child.stdout.strip().splitlines()[-1]), "sensors": bench_sensors(args.world, args.n)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sim_speed.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
