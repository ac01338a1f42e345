"""``cvloop render``: the preview a new user looks at first (ground image, tile, frame.json, map)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

import frames
from errors import CvloopError, RouteError
from scenarios import load_scenario
from sim.sensors import GroundCamera, SatelliteCamera
from sim.traffic import TrafficSim, plan_route
from sim.world import build_world


def out_dir(path: str | Path) -> Path:
    """Create (or reuse) an output folder; a clear error when it cannot be written."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise CvloopError(f"cannot write to output folder {out}: {exc.strerror or exc}") from None
    return out


def write_png(path: Path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise CvloopError(f"could not write {path}")


def world_map(world, sat: SatelliteCamera, route_xy: np.ndarray | None, max_px: int = 2048) -> np.ndarray:
    """The satellite map of the whole world (downsampled to at most ``max_px``), route drawn in red."""
    img = sat.map
    scale = min(1.0, max_px / max(img.shape[:2]))
    small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else img.copy()
    if route_xy is not None and len(route_xy) > 1:
        uv = sat.map_georef.uv_from_xy(route_xy) * scale
        cv2.polylines(small, [np.round(uv * 16).astype(np.int32)], False, (255, 0, 0), 3, cv2.LINE_AA, 4)
        cv2.circle(small, tuple(np.round(uv[0]).astype(int)), 8, (0, 255, 0), -1)
    return small


def render_command(args) -> int:
    scenario = load_scenario(args.scenario).with_world(args.world)
    seed = scenario.seed if args.seed is None else args.seed
    out = out_dir(args.out)
    print(f"building world {scenario.world} ...", flush=True)
    world = build_world(scenario.world)
    length_m = scenario.route.length_m if args.route_m is None else args.route_m
    try:
        route = plan_route(world.network, length_m, np.random.default_rng([seed, 1]))
    except RouteError as exc:
        raise RouteError(f"{exc} on world {scenario.world}; ask for less with --route-m") from None
    K = frames.Intrinsics.paper() if args.paper else frames.Intrinsics.kitti_like()
    cam = GroundCamera(world, K, conditions=scenario.ground)
    sat = SatelliteCamera(world, scenario.satellite)
    with TrafficSim(world.network, route, seed=seed, density=scenario.traffic.density_per_lane_km,
                    ego_speed_mps=scenario.route.speed_mps) as sim:
        for _ in range(max(0, args.step)):
            if not sim.step():
                raise CvloopError(f"the ego finished its route before step {args.step}")
        ego = sim.ego()
        traffic = sim.traffic_around()
    frame = cam.render(ego.xy, ego.yaw_rad, traffic=traffic, rng=np.random.default_rng([seed, args.step]))
    tile, geo = sat.tile(ego.xy, args.tile_px)
    write_png(out / "ground.png", frame.image)
    write_png(out / "tile.png", tile)
    meta = {
        "scenario": scenario.name,
        "world": scenario.world,
        "seed": seed,
        "step": args.step,
        "time_s": ego.time_s,
        **frame.to_dict(),
        "tile": geo.to_dict(),
        "traffic_vehicles_in_view_radius": len(traffic.boxes),
        "world_extent_m": list(world.extent),
        "world_summary": world.summary(),
    }
    (out / "frame.json").write_text(json.dumps(meta, indent=2))
    written = ["ground.png", "tile.png", "frame.json"]
    if args.map:
        route_xy = np.concatenate([world.network.edges[e].lanes[0].shape for e in route.edges])
        write_png(out / "map.png", world_map(world, sat, route_xy))
        written.append("map.png")
    print(f"wrote {', '.join(written)} to {out}")
    return 0
