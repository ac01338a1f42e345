"""``cvloop export``: a split's queries written as an on-disk dataset that other codebases can train and test on.

Layout (KITTI-like: one folder per world and capture time)::

    OUT/
      index.csv                      one row per query (columns: COLUMNS)
      export.json                    the split, its protocol, provenance
      <world>/<time>/ground/<id>.png  the ground image, rendered at the truth (RGB)
      <world>/<time>/satellite/<id>.png  the satellite tile around the prior (RGB, north-up)

``<world>`` is the world spec made a file name (``benchmarks.drift.slug``), ``<time>`` the split's capture-time
index as ``time<k>``, ``<id>`` the query's six-digit index. Poses are in the world frame of ``frames`` (x east,
y north [m], yaw counter-clockwise from east [rad]); intrinsics in pixels (pixel (0, 0) the centre of the
top-left pixel); the tile's georeference is its centre [m], metres per pixel and size (u east, v south).
:func:`read_export` reads it back as (Query, truth Pose) pairs.
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

import frames
from benchmarks.drift import slug
from benchmarks.eval import SplitSensors, render_query, select_queries
from benchmarks.provenance import SCHEMA_VERSION, provenance, write_json
from benchmarks.render import out_dir, write_png
from errors import CvloopError
from interfaces import Pose, Query

COLUMNS = ("id", "world", "time", "ground", "satellite", "truth_x_m", "truth_y_m", "truth_yaw_rad", "prior_x_m",
           "prior_y_m", "prior_yaw_rad", "search_range_m", "rotation_range_deg", "fx_px", "fy_px", "cx_px", "cy_px",
           "width_px", "height_px", "mount_forward_m", "mount_left_m", "mount_height_m", "mount_pitch_rad",
           "mount_roll_rad", "tile_center_x_m", "tile_center_y_m", "tile_m_per_px", "tile_width_px", "tile_height_px",
           "tile_rotation_rad")


def _row(i: int, q, query: Query, truth: Pose, ground: str, satellite: str) -> dict:
    K, m, g = query.intrinsics, query.mount, query.tile_geo
    return dict(zip(COLUMNS, (
        i, q.world, q.time, ground, satellite, *map(float, truth.xy), truth.yaw_rad, *map(float, query.prior_xy),
        query.prior_yaw_rad, query.search_range_m, query.rotation_range_deg, K.fx, K.fy, K.cx, K.cy, K.width, K.height,
        m.forward_m, m.left_m, m.height_m, m.pitch_rad, m.roll_rad, *map(float, g.center_xy), g.m_per_px, g.width,
        g.height, g.rotation_rad)))


def export(split: str, out: Path, n: int | None = None, world: str | None = None, query_seed: int = 0,
           progress: bool = True) -> Path:
    """Write the queries of ``split`` (selected as ``cvloop eval`` selects them) into ``out``; returns index.csv."""
    doc, queries, drawn = select_queries(split, n, world, query_seed)
    out = out_dir(out)
    sensors = SplitSensors(doc["times"])
    order = sorted(range(len(queries)), key=lambda i: (queries[i].world, queries[i].time))
    rows = []
    for i in tqdm(order, disable=not progress, desc=f"export {doc['split']}", unit="q"):
        q = queries[i]
        query, truth = render_query(sensors, q, doc["shift_m"], doc["rot_deg"])
        folder = Path(slug(q.world)) / f"time{q.time}"
        ground, satellite = folder / "ground" / f"{i:06d}.png", folder / "satellite" / f"{i:06d}.png"
        for rel, img in ((ground, query.ground), (satellite, query.tile)):
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            write_png(out / rel, img)
        rows.append(_row(i, q, query, truth, ground.as_posix(), satellite.as_posix()))
    rows.sort(key=lambda r: r["id"])
    index = out / "index.csv"
    with index.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    write_json(out / "export.json", {"schema_version": SCHEMA_VERSION, "split": doc["split"], "n": len(rows),
                                     "shift_m": doc["shift_m"], "rot_deg": doc["rot_deg"], "times": doc["times"],
                                     "drawn_on_world": drawn, "columns": list(COLUMNS),
                                     "provenance": provenance([], split=split, world=world, n=n,
                                                              query_seed=query_seed if drawn else None)})
    return index


def read_export(folder: str | Path) -> list[tuple[Query, Pose]]:
    """An exported dataset as (Query, truth) pairs, in the order of its index; an error names a missing or
    damaged file."""
    folder = Path(folder)
    index = folder / "index.csv"
    try:
        with index.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except FileNotFoundError:
        raise CvloopError(f"not an exported dataset: {index} is missing") from None
    out = []
    for r in rows:
        try:
            f = {k: float(r[k]) for k in COLUMNS if k not in ("world", "ground", "satellite")}
        except (KeyError, TypeError, ValueError) as exc:
            raise CvloopError(f"{index}: row {r.get('id')} is damaged ({exc})") from None
        images = []
        for key in ("ground", "satellite"):
            img = cv2.imread(str(folder / r[key]), cv2.IMREAD_COLOR)
            if img is None:
                raise CvloopError(f"{folder / r[key]}: missing or not an image")
            images.append(np.ascontiguousarray(img[..., ::-1]))
        K = frames.Intrinsics(int(f["width_px"]), int(f["height_px"]), f["fx_px"], f["fy_px"], f["cx_px"], f["cy_px"])
        mount = frames.CameraMount(f["mount_forward_m"], f["mount_left_m"], f["mount_height_m"], f["mount_pitch_rad"],
                                   f["mount_roll_rad"])
        geo = frames.TileGeoref((f["tile_center_x_m"], f["tile_center_y_m"]), f["tile_m_per_px"],
                                int(f["tile_width_px"]), int(f["tile_height_px"]), f["tile_rotation_rad"])
        query = Query(images[0], images[1], geo, np.array([f["prior_x_m"], f["prior_y_m"]]), f["prior_yaw_rad"], K,
                      mount, f["search_range_m"], f["rotation_range_deg"])
        out.append((query, Pose(np.array([f["truth_x_m"], f["truth_y_m"]]), f["truth_yaw_rad"])))
    return out


def export_command(args) -> int:
    index = export(args.split, Path(args.out), args.n, args.world, args.query_seed, progress=not args.quiet)
    print(f"wrote {index} and its images under {index.parent}")
    return 0
