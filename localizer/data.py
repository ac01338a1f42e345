"""Training pairs generated on the fly from simulator worlds, deterministic in a seed.

Each sample: a true pose on a lane of one of the worlds (up to ``lateral_m`` off its centreline; a share
``junction_share`` of them near a junction, see :func:`localizer.query_splits.sample_poses`), a
prior offset uniform within +-``shift_m`` (lateral and longitudinal, true vehicle frame) and
+-``rot_deg``, the ground image at the truth (that sample's capture time), the satellite tile around
the prior (the same time's satellite capture), both resized to the model's input sizes. Samples come
in runs of ``run`` from one (world, time) so that only one world's sensors are held at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

import frames
from localizer.model import SeedConfig
from localizer.projection import scale_intrinsics
from localizer.query_splits import SPLIT_TIMES, sample_poses


@dataclass
class Batch:
    ground: torch.Tensor  # [B, 3, h, w] 0..1
    sat: torch.Tensor  # [B, 3, S, S] 0..1
    K: torch.Tensor  # [B, 3, 3] ground intrinsics at the model's input size
    yaw0: torch.Tensor  # [B] prior yaw [rad]
    target: torch.Tensor  # [B, 3] (true yaw - prior yaw [deg], tx, ty [m] from the tile centre = prior)


class PairGenerator:
    def __init__(self, cfg: SeedConfig, worlds: list[str], times=None, seed: int = 0, shift_m: float = 20.0,
                 rot_deg: float = 10.0, run: int = 32, lateral_m: float = 0.5, junction_share: float = 0.0,
                 junction_m: float = 30.0) -> None:
        self.cfg, self.worlds = cfg, list(worlds)
        self.times = times or SPLIT_TIMES["train"]
        self.rng = np.random.default_rng(seed)
        self.shift_m, self.rot_deg, self.run, self.lateral_m = shift_m, rot_deg, run, lateral_m
        self.junction_share, self.junction_m = junction_share, junction_m
        self._key = None
        self._left = 0
        self._built: dict = {}

    def _sensors(self):
        from sim.world import build_world

        if self._left <= 0:
            self._key = (int(self.rng.integers(len(self.worlds))), int(self.rng.integers(len(self.times))))
            self._left = self.run
        if self._built.get("key") != self._key:
            w_i, t_i = self._key
            spec = self.worlds[w_i]
            world = self._built["world"] if self._built.get("spec") == spec else build_world(spec)
            self._built = {"spec": spec, "key": self._key, "world": world, "cams": cameras(world, self.times[t_i])}
        self._left -= 1
        return self._built["world"], self._built["cams"]

    def state(self) -> dict:
        """Everything needed to continue the same stream of samples (for checkpoints)."""
        return {"rng": self.rng.bit_generator.state, "key": list(self._key) if self._key else None, "left": self._left}

    def restore(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self._key = tuple(state["key"]) if state["key"] is not None else None
        self._left = int(state["left"])

    def sample(self):
        world, (cam, sat) = self._sensors()
        (x, y, yaw), = sample_poses(world, 1, self.rng, self.lateral_m, self.junction_share, self.junction_m)
        d_lon, d_lat = self.rng.uniform(-self.shift_m, self.shift_m, 2)
        d_yaw = float(self.rng.uniform(-self.rot_deg, self.rot_deg))
        return render_pair(self.cfg, cam, sat, (x, y, yaw), (d_lon, d_lat, d_yaw), self.rng)

    def batch(self, n: int) -> Batch:
        return to_batch(self.cfg, [self.sample() for _ in range(n)])


def cameras(world, time):
    """The ground camera and satellite capture of one capture time ((ground: sun azimuth, elevation, season),
    (satellite: the same)) on ``world``."""
    from sim.sensors import GroundCamera, GroundConditions, SatelliteCamera, SatelliteCapture

    (ga, ge, gs), (sa, se, ss) = time
    return (GroundCamera(world, conditions=GroundConditions(ga, ge, gs)),
            SatelliteCamera(world, SatelliteCapture(sa, se, ss)))


def render_pair(cfg: SeedConfig, cam, sat, truth, offset, rng: np.random.Generator):
    """One pair as the model takes it: the ground image at ``truth`` (x, y [m], yaw [rad]) from ``cam``, the
    tile of ``sat`` around the prior (``offset`` = longitudinal, lateral [m] in the true vehicle frame and
    heading [deg] from the truth), both at the model's input sizes; (ground, tile, intrinsics, prior yaw,
    target = (-d_yaw [deg], east, north [m] of the truth from the prior))."""
    x, y, yaw = truth
    d_lon, d_lat, d_yaw = offset
    t_xy = np.array([x, y])
    prior = t_xy + frames.rot2(yaw) @ np.array([d_lon, d_lat])
    ground = cam.render(t_xy, yaw, rng=rng).image
    tile, _ = sat.tile(prior, cfg.sat_px, cfg.sat_m_per_px)
    h, w = cfg.ground_hw
    ground = cv2.resize(ground, (w, h), interpolation=cv2.INTER_AREA)
    t = t_xy - prior  # east, north [m]
    return ground, tile, cam.K, float(frames.wrap_pi(yaw + math.radians(d_yaw))), np.array([-d_yaw, t[0], t[1]],
                                                                                        np.float32)


def to_batch(cfg: SeedConfig, items: list) -> Batch:
    """Pairs of :func:`render_pair` stacked into a :class:`Batch`."""
    n = len(items)
    h, w = cfg.ground_hw
    K0 = torch.as_tensor(items[0][2].K, dtype=torch.float32)
    K = scale_intrinsics(K0, w / items[0][2].width)
    to = lambda a: torch.as_tensor(np.stack(a), dtype=torch.float32).permute(0, 3, 1, 2) / 255.0  # noqa: E731
    return Batch(
        to([i[0] for i in items]),
        to([i[1] for i in items]),
        K[None].repeat(n, 1, 1),
        torch.tensor([i[3] for i in items], dtype=torch.float32),
        torch.as_tensor(np.stack([i[4] for i in items])),
    )


def split_pairs(cfg: SeedConfig, doc: dict, n: int) -> Batch:
    """``n`` queries of a stored split (``localizer.query_splits.load_split``), spread over its worlds, rendered
    as training pairs (each query's own capture time and rendering seed): a fixed set to select on."""
    from sim.world import build_world

    qs = doc["queries"]
    qs = qs[:: max(1, len(qs) // n)][:n]
    items, built = [], {}
    for q in sorted(qs, key=lambda q: (q.world, q.time)):
        if built.get("key") != (q.world, q.time):
            world = built["world"] if built.get("spec") == q.world else build_world(q.world)
            built = {"key": (q.world, q.time), "spec": q.world, "world": world,
                     "cams": cameras(world, doc["times"][q.time])}
        cam, sat = built["cams"]
        items.append(render_pair(cfg, cam, sat, (q.x_m, q.y_m, q.yaw_rad), (q.d_lon_m, q.d_lat_m, q.d_yaw_deg),
                                 np.random.default_rng(q.seed)))
    return to_batch(cfg, items)
