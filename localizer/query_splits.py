"""The paper's single-query protocol on simulator data: splits, stored test offsets, queries.

A split is a list of queries, each a true pose on a lane of a world, a prior offset in the true
vehicle frame (uniform within +-``shift_m`` lateral and longitudinal and +-``rot_deg`` heading, the
paper's KITTI protocol) and the capture conditions of both sensors. Test splits are stored as JSON
files in ``localizer/splits/`` together with the command and seed that made them, so that every
localizer is measured on the same offsets.

* ``train``: 28 worlds of the kinds grid, spider and random in every style (the training worlds; none of
  test2's highway kind, nor its spider in the urban style or its random in the suburban one);
* ``test1``: the first four training worlds, other places (another sampling seed) and other capture times;
* ``test2``: worlds of seeds and kinds never seen in training (and other capture times);
* ``val``: worlds of seeds of their own (neither training's nor test2's) and capture times of their own,
  for choosing checkpoints and recipes (``TrainConfig.val_every``); the test splits are for reporting only;
* ``val-oneway``: two random worlds whose roads are all one-way and a grid whose inner streets are, of seeds of their
  own, val's capture times: a road type neither the train split nor val has (test2's highway carriageways are
  one-way), to choose on beside val;
* ``val-lanes``: three worlds of roads of three and four lanes a direction (one-way and two-way), of seeds of their
  own, val's capture times: a road width neither the train split nor val has, to choose on beside val;
* ``test2-junction`` (a file of split test2): test2's worlds and times, every truth near a junction (on its
  interior lanes or within 30 m of a lane's end or start, which the others never draw).

Imports sim only to generate the data (worlds, renderings).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import frames
from errors import CvloopError

SPLIT_DIR = Path(__file__).resolve().parent / "splits"

# World specs per split. test1 reuses the training worlds; test2's seeds and kinds are unseen.
SPLIT_WORLDS = {
    "train": ["grid:seed=11", "grid:seed=12,style=suburban", "spider:seed=13", "random:seed=14,style=urban",
              "grid:seed=101,blocks=3", "grid:seed=102,blocks=4,block_m=100,style=suburban",
              "grid:seed=103,blocks=3,block_m=150,style=rural", "grid:seed=104,blocks=4,perturb_m=15",
              "grid:seed=105,blocks=3,style=suburban,lanes=2", "grid:seed=106,blocks=5,block_m=90",
              "grid:seed=107,blocks=4,style=rural,trees=0.9", "grid:seed=108,blocks=3,block_m=110,parking=0.8",
              "spider:seed=109,arms=4", "spider:seed=110,arms=5,style=rural", "spider:seed=111,arms=6,circles=3",
              "spider:seed=112,arms=8,radius_m=70,style=rural", "spider:seed=113,arms=5,circles=3,lanes=2",
              "spider:seed=114,arms=7,circles=3", "spider:seed=115,arms=4,radius_m=110,trees=0.9",
              "spider:seed=116,arms=6,circles=2,style=rural",
              "random:seed=117,style=urban,iterations=80", "random:seed=118,style=urban,lanes=2",
              "random:seed=119,style=rural", "random:seed=120,iterations=40,style=urban",
              "random:seed=121,min_m=50,max_m=120,style=urban", "random:seed=122,style=rural,trees=0.9",
              "random:seed=123,iterations=40,style=urban,parking=0.8",
              "random:seed=124,min_m=90,max_m=200,style=rural"],
    "test1": ["grid:seed=11", "grid:seed=12,style=suburban", "spider:seed=13", "random:seed=14,style=urban"],
    "test2": ["grid:seed=21,blocks=5,block_m=140", "spider:seed=22,arms=6,style=urban",
              "random:seed=23,style=suburban", "highway:layout=merge,seed=24,length_m=1200"],
    "val": ["grid:seed=31,blocks=4,block_m=130,style=suburban", "spider:seed=32,arms=5", "random:seed=33,style=urban"],
    # Roads of one direction only (random worlds with bidi = 0, a grid of one-way inner streets), which neither the
    # train split nor val has: the road type of test2's highway carriageways, on training kinds (docs/findings.md,
    # "One-way roads", "One-way streets on grids"). The grid came last: the two random worlds' queries are those of
    # the split before it (one generator drawn world after world, 100 queries each).
    "val-oneway": ["random:seed=34,style=rural,bidi=0.0", "random:seed=35,style=urban,bidi=0.0,lanes=2",
                   "grid:seed=36,bidi=0.0"],
    # Roads of three and four lanes a direction, which neither the train split nor val has (docs/findings.md,
    # "Roads of three lanes").
    "val-lanes": ["random:seed=37,style=rural,bidi=0.0,lanes=3,lane_m=3.75", "spider:seed=38,arms=5,lanes=3",
                  "grid:seed=39,style=suburban,bidi=0.0,lanes=4"],
}
# The splits that choices and the unseen-world figures are made on: no training world may share a seed with theirs.
HELD_OUT_SPLITS = ("val", "val-oneway", "val-lanes", "test2")
# Capture conditions: (ground: sun azimuth, elevation, season), (satellite: azimuth, elevation, season).
SPLIT_TIMES = {
    "train": [((220.0, 38.0, "summer"), (150.0, 55.0, "spring")), ((100.0, 30.0, "spring"), (200.0, 45.0, "summer")),
              ((250.0, 25.0, "autumn"), (160.0, 60.0, "summer"))],
    "test1": [((140.0, 45.0, "summer"), (230.0, 40.0, "autumn")), ((200.0, 50.0, "spring"), (120.0, 35.0, "summer"))],
    "test2": [((140.0, 45.0, "summer"), (230.0, 40.0, "autumn")), ((200.0, 50.0, "spring"), (120.0, 35.0, "summer"))],
    "val": [((170.0, 42.0, "summer"), (210.0, 48.0, "autumn")), ((230.0, 35.0, "spring"), (140.0, 50.0, "summer"))],
}
SPLIT_TIMES["val-oneway"] = SPLIT_TIMES["val-lanes"] = SPLIT_TIMES["val"]
SPLIT_SEEDS = {"train": 1000, "test1": 2000, "test2": 3000, "val": 4000, "val-oneway": 4100, "val-lanes": 4200}
QUERY_TILE_M_PER_PX = 0.2  # the satellite tile a query carries, as the paper's (512 px for +-20 m priors)


def query_tile_px(shift_m: float, m_per_px: float = QUERY_TILE_M_PER_PX) -> int:
    """A query's tile size [px]: the protocol's 512 px at 0.2 m/px (102 m) for +-20 m, grown with the prior so
    that the tile still reaches 31 m beyond the search area."""
    return max(512, 32 * int(math.ceil(2 * (shift_m + 31.2) / m_per_px / 32)))


@dataclass(frozen=True)
class QuerySpec:
    """One query: truth, prior offset (vehicle frame of the truth) and capture conditions."""

    world: str
    x_m: float
    y_m: float
    yaw_rad: float
    d_lon_m: float  # prior = truth + R(yaw) (d_lon, d_lat)
    d_lat_m: float
    d_yaw_deg: float
    time: int  # index into SPLIT_TIMES[split]
    seed: int  # rendering noise of this query

    @property
    def truth(self) -> tuple[np.ndarray, float]:
        return np.array([self.x_m, self.y_m]), self.yaw_rad

    @property
    def prior(self) -> tuple[np.ndarray, float]:
        xy = np.array([self.x_m, self.y_m]) + frames.rot2(self.yaw_rad) @ np.array([self.d_lon_m, self.d_lat_m])
        return xy, float(frames.wrap_pi(self.yaw_rad + math.radians(self.d_yaw_deg)))


def sample_poses(world, n: int, rng: np.random.Generator, lateral_m: float = 0.5, junction_share: float = 0.0,
                 junction_m: float = 30.0) -> list[tuple[float, float, float]]:
    """n poses on lanes (length-weighted), heading along the lane, up to ``lateral_m`` off the centreline
    (uniform; the test splits keep the default 0.5 m, a vehicle keeping its lane).

    A lane's pose lies 10-90 % along it, so the last and first metres of a road before and after a junction
    are never drawn. With probability ``junction_share`` a pose is drawn near a junction instead: a third of
    those on a junction's interior lanes (anywhere along them), the rest within ``junction_m`` of a lane's end
    or of its start (even odds). ``junction_share = 0`` draws exactly what it always did from ``rng``."""
    from sim import geometry2d as g2

    def by_length(lanes):
        lengths = np.array([g2.polyline_length(lane.shape) for lane in lanes])
        return lanes, lengths, lengths / lengths.sum()

    lanes, lengths, p = by_length([lane for e in sorted(world.network.edges.values(), key=lambda e: e.id)
                                   for lane in e.lanes])
    inner = [lane for lane in sorted(world.network.internal_lanes, key=lambda lane: lane.id)
             if g2.polyline_length(lane.shape) >= 1.0] if junction_share > 0 else []
    inner = by_length(inner) if inner else None
    out = []
    for _ in range(n):
        near = junction_share > 0 and rng.random() < junction_share
        if near and inner is not None and rng.random() < 1 / 3:
            k = int(rng.choice(len(inner[0]), p=inner[2]))
            lane, at = inner[0][k], rng.uniform(0.0, 1.0) * inner[1][k]
        else:
            k = int(rng.choice(len(lanes), p=p))
            lane, length = lanes[k], lengths[k]
            if near:
                back = rng.uniform(0.0, min(junction_m, length))
                at = length - back if rng.random() < 0.5 else back
            else:
                at = rng.uniform(0.1, 0.9) * length
        c, t = g2.point_at(lane.shape, at)
        c = c + np.array([-t[1], t[0]]) * rng.uniform(-lateral_m, lateral_m)
        out.append((float(c[0]), float(c[1]), float(math.atan2(t[1], t[0]))))
    return out


def make_split(split: str, n: int, seed: int | None = None, shift_m: float = 20.0, rot_deg: float = 10.0,
               worlds: list[str] | None = None, junction_share: float = 0.0) -> list[QuerySpec]:
    """Queries of a split, deterministic in ``seed`` (default: the split's own); ``junction_share`` of the
    truths near a junction (:func:`sample_poses`; the stored test1 / test2 have none)."""
    from sim import scene

    if split not in SPLIT_WORLDS:
        raise CvloopError(f"unknown split {split!r}; known: {sorted(SPLIT_WORLDS)}")
    seed = SPLIT_SEEDS[split] if seed is None else seed
    rng = np.random.default_rng(seed)
    worlds = worlds or SPLIT_WORLDS[split]
    per = [n // len(worlds) + (1 if i < n % len(worlds) else 0) for i in range(len(worlds))]
    out = []
    for spec, k in zip(worlds, per):
        w = scene.world(spec)
        for x, y, yaw in sample_poses(w, k, rng, junction_share=junction_share):
            out.append(QuerySpec(str(w.spec), x, y, yaw, float(rng.uniform(-shift_m, shift_m)),
                                 float(rng.uniform(-shift_m, shift_m)), float(rng.uniform(-rot_deg, rot_deg)),
                                 int(rng.integers(len(SPLIT_TIMES[split]))), int(rng.integers(2**31 - 1))))
    return out


def save_split(path: Path, split: str, queries: list[QuerySpec], command: str, seed: int, shift_m: float,
               rot_deg: float) -> Path:
    doc = {"split": split, "n": len(queries), "command": command, "seed": seed, "shift_m": shift_m, "rot_deg": rot_deg,
           "times": SPLIT_TIMES[split], "queries": [asdict(q) for q in queries]}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    return path


def load_split(split_or_path: str) -> dict:
    """A stored split by name (``localizer/splits/<name>.json``) or path; queries as QuerySpec."""
    path = Path(split_or_path)
    if not path.suffix:
        path = SPLIT_DIR / f"{split_or_path}.json"
    try:
        doc = json.loads(path.read_text())
        doc["queries"] = [QuerySpec(**q) for q in doc["queries"]]
    except FileNotFoundError:
        raise CvloopError(f"split file not found: {path} (make it with `python -m localizer.query_splits`)") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise CvloopError(f"{path} is not a split file ({exc})") from None
    return doc


def main(argv=None) -> int:
    """``python -m localizer.query_splits --split test1 --n 1000``: write a split file."""
    import argparse
    import sys

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--split", default="test2", choices=sorted(SPLIT_WORLDS),
                   help="the split whose worlds, capture times and seed are used (default test2)")
    p.add_argument("--world", default=None, help="draw on this world spec instead of the split's worlds")
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--shift-m", type=float, default=20.0)
    p.add_argument("--rot-deg", type=float, default=10.0)
    p.add_argument("--junction-share", type=float, default=0.0,
                   help="share of the truths near a junction (0..1; its interiors and 30 m either side)")
    p.add_argument("--out", default=None, help="default: localizer/splits/<split>.json")
    args = p.parse_args(argv)
    seed = SPLIT_SEEDS[args.split] if args.seed is None else args.seed
    if not 0.0 <= args.junction_share <= 1.0:
        p.error(f"--junction-share {args.junction_share}: 0..1")
    if args.n < 1 or args.seed is not None and args.seed < 0:
        p.error(f"--n {args.n} / --seed {args.seed}: at least one query and a seed >= 0")
    if args.world is not None and args.out is None:
        p.error("--world: name the split file with --out")
    worlds = None
    if args.world is not None:
        from sim.spec import parse_world_spec

        worlds = [str(parse_world_spec(args.world))]
    queries = make_split(args.split, args.n, seed, args.shift_m, args.rot_deg, worlds=worlds,
                         junction_share=args.junction_share)
    out = Path(args.out) if args.out else SPLIT_DIR / f"{args.split}.json"
    command = "python -m localizer.query_splits " + " ".join(sys.argv[1:] if argv is None else argv)
    print(save_split(out, args.split, queries, command, seed, args.shift_m, args.rot_deg))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
