"""Training pairs generated on the fly from simulator worlds, deterministic in a seed.

Each sample: a true pose on a lane of one of the worlds (up to ``lateral_m`` off its centreline; a share
``junction_share`` of them near a junction, see :func:`localizer.query_splits.sample_poses`), a
prior offset uniform within +-``shift_m`` (lateral and longitudinal, true vehicle frame) and
+-``rot_deg``, the ground image at the truth (that sample's capture time), the satellite tile around
the prior (the same time's satellite capture) as a query carries it, both made into the model's inputs by
:mod:`localizer.inputs`, the path serving takes. ``pool`` (world, capture time) pairs are held at once and
each sample comes from one of them at random, so that a batch mixes worlds; each is replaced by a new
draw after it has given ``run`` samples (memory: ``pool`` worlds' sensors, and the process's kept world,
:mod:`sim.scene`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

import frames
from localizer.inputs import ground_input, tile_input, tile_turn, to_model_frame, to_tensor
from localizer.model import SeedConfig
from localizer.query_splits import QUERY_TILE_M_PER_PX, SPLIT_TIMES, query_tile_px, sample_poses


@dataclass
class Batch:
    ground: torch.Tensor  # [B, 3, h, w] 0..1
    sat: torch.Tensor  # [B, 3, S, S] 0..1
    K: torch.Tensor  # [B, 3, 3] ground intrinsics at the model's input size
    yaw0: torch.Tensor  # [B] prior yaw [rad] in the model's frame (``SeedConfig.tile_frame``)
    target: torch.Tensor  # [B, 3] (true yaw - prior yaw [deg], tx, ty [m] from the tile centre = prior, that frame)

    def to(self, device) -> "Batch":
        """The same batch on ``device``."""
        return Batch(*(getattr(self, f).to(device) for f in ("ground", "sat", "K", "yaw0", "target")))


class PairGenerator:
    def __init__(self, cfg: SeedConfig, worlds: list[str], times=None, seed: int = 0, shift_m: float = 20.0,
                 rot_deg: float = 10.0, run: int = 32, lateral_m: float = 0.5, junction_share: float = 0.0,
                 junction_m: float = 30.0, pool: int = 1, rot_near_share: float = 0.0,
                 rot_near_deg: float = 2.0) -> None:
        if pool < 1 or run < 1:
            raise ValueError(f"pool {pool} / run {run}: both >= 1")
        self.cfg, self.worlds = cfg, list(worlds)
        self.times = times or SPLIT_TIMES["train"]
        self.rng = np.random.default_rng(seed)
        self.shift_m, self.rot_deg, self.run, self.lateral_m = shift_m, rot_deg, run, lateral_m
        self.junction_share, self.junction_m = junction_share, junction_m
        self.pool = pool
        # A share of priors whose heading lies within +-rot_near_deg (never beyond rot_deg) instead of +-rot_deg;
        # 0 draws exactly the stream it drew without it.
        self.rot_near_share, self.rot_near_deg = rot_near_share, rot_near_deg
        self._slots: list[list] = []  # per held pair: [world index, time index, samples left]
        self._built: dict = {}  # (world index, time index) -> (world, cameras); the held ones only

    def _sensors(self):
        """The world and cameras of the next sample's (world, time): a slot drawn from the pool (the only one
        when ``pool`` is 1), refilled with a new draw when it has given ``run`` samples."""
        while len(self._slots) < self.pool:
            self._slots.append([0, 0, 0])
        i = int(self.rng.integers(self.pool)) if self.pool > 1 else 0
        slot = self._slots[i]
        if slot[2] <= 0:
            slot[:] = [int(self.rng.integers(len(self.worlds))), int(self.rng.integers(len(self.times))), self.run]
        slot[2] -= 1
        return self._held(slot[0], slot[1])

    def _held(self, w_i: int, t_i: int):
        from sim import scene

        if (w_i, t_i) not in self._built:
            held = next((v[0] for k, v in self._built.items() if k[0] == w_i), None)  # the world another slot holds
            world = scene.world(self.worlds[w_i]) if held is None else held
            self._built[(w_i, t_i)] = (world, cameras(self.worlds[w_i] if held is None else held, self.times[t_i]))
        keys = {(s[0], s[1]) for s in self._slots}
        self._built = {k: v for k, v in self._built.items() if k in keys}  # only the pool's sensors are held
        return self._built[(w_i, t_i)]

    def state(self) -> dict:
        """Everything needed to continue the same stream of samples (for checkpoints)."""
        return {"rng": self.rng.bit_generator.state, "slots": [list(s) for s in self._slots]}

    def restore(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        if "slots" in state:
            self._slots = [[int(a), int(b), int(c)] for a, b, c in state["slots"]]
        else:  # a checkpoint of one held pair (key, left)
            self._slots = [] if state["key"] is None else [[*map(int, state["key"]), int(state["left"])]]

    def sample(self):
        world, (cam, sat) = self._sensors()
        (x, y, yaw), = sample_poses(world, 1, self.rng, self.lateral_m, self.junction_share, self.junction_m)
        d_lon, d_lat = self.rng.uniform(-self.shift_m, self.shift_m, 2)
        rot = self.rot_deg
        if self.rot_near_share > 0.0 and self.rng.random() < self.rot_near_share:
            rot = min(rot, self.rot_near_deg)
        d_yaw = float(self.rng.uniform(-rot, rot))
        return render_pair(self.cfg, cam, sat, (x, y, yaw), (d_lon, d_lat, d_yaw), self.rng, self.shift_m)

    def batch(self, n: int) -> Batch:
        return to_batch([self.sample() for _ in range(n)])


def cameras(world, time):
    """The ground camera and satellite capture of one capture time ((ground: sun azimuth, elevation, season),
    (satellite: the same)) on ``world``: a spec's the process keeps (:mod:`sim.scene`), a ``World`` object's
    built for it."""
    from sim import scene
    from sim.sensors import GroundConditions, SatelliteCapture
    from sim.world import World

    (ga, ge, gs), (sa, se, ss) = time
    ground, capture = GroundConditions(ga, ge, gs), SatelliteCapture(sa, se, ss)
    if isinstance(world, World):
        return scene.cameras(world, "default", ground, capture)
    return scene.ground_camera(world, "default", ground), scene.satellite_camera(world, capture)


def render_pair(cfg: SeedConfig, cam, sat, truth, offset, rng: np.random.Generator, shift_m: float = 20.0):
    """One pair as the model takes it: the ground image at ``truth`` (x, y [m], yaw [rad]) from ``cam`` and the
    tile of ``sat`` around the prior (``offset`` = longitudinal, lateral [m] in the true vehicle frame and
    heading [deg] from the truth) as a query of a +-``shift_m`` protocol carries it, both made into the model's
    inputs as serving makes them (:mod:`localizer.inputs`), in the model's frame (``cfg.tile_frame``); (ground
    [h, w, 3] uint8, tile [S, S, 3] uint8, intrinsics [3, 3], prior yaw, target = (-d_yaw [deg], the truth's
    offset [m] from the prior along the tile's +u and -v axes: east and north for a north-up tile))."""
    x, y, yaw = truth
    d_lon, d_lat, d_yaw = offset
    t_xy = np.array([x, y])
    prior = t_xy + frames.rot2(yaw) @ np.array([d_lon, d_lat])
    prior_yaw = float(frames.wrap_pi(yaw + math.radians(d_yaw)))
    turn = tile_turn(cfg, prior_yaw)
    ground, K = ground_input(cam.render(t_xy, yaw, rng=rng).image, cam.K, cfg)
    tile, geo = sat.tile(prior, query_tile_px(shift_m), QUERY_TILE_M_PER_PX)
    tile, _ = tile_input(tile, geo, cfg, cfg.sat_px, turn)  # the trained size (serving's for +-search_m)
    yaw0, t = to_model_frame(turn, prior_yaw, t_xy - prior)
    return ground, tile, K, yaw0, np.array([-d_yaw, t[0], t[1]], np.float32)


def to_batch(items: list) -> Batch:
    """Pairs of :func:`render_pair` stacked into a :class:`Batch`."""
    return Batch(
        to_tensor([i[0] for i in items]),
        to_tensor([i[1] for i in items]),
        torch.stack([i[2] for i in items]),
        torch.tensor([i[3] for i in items], dtype=torch.float32),
        torch.as_tensor(np.stack([i[4] for i in items])),
    )


def split_pairs(cfg: SeedConfig, doc: dict, n: int) -> Batch:
    """``n`` queries of a stored split (``localizer.query_splits.load_split``), spread over its worlds, rendered
    as training pairs (each query's own capture time and rendering seed): a fixed set to select on."""
    qs = doc["queries"]
    qs = qs[:: max(1, len(qs) // n)][:n]
    items = []
    for q in sorted(qs, key=lambda q: (q.world, q.time)):
        cam, sat = cameras(q.world, doc["times"][q.time])
        items.append(render_pair(cfg, cam, sat, (q.x_m, q.y_m, q.yaw_rad), (q.d_lon_m, q.d_lat_m, q.d_yaw_deg),
                                 np.random.default_rng(q.seed), doc["shift_m"]))
    return to_batch(items)
