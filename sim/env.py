"""The gymnasium adapter of the closed loop: ``gymnasium.make("CrossViewLoop-v0")``."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import frames
from interfaces import Fix, Query
from sim.fusion import FusionMode
from sim.loop import LoopCore, Observation, StepInfo
from sim.scenario import Scenario

BIG = 1e6


class CrossViewLoopEnv(gym.Env):
    """Drive a route while odometry drifts; answer due fixes with a pose correction.

    ## Description
    SUMO drives the ego along a route of the scenario's world (``control.mode = "closed"``:
    highway-env's controllers steer it by the *estimate*, see :mod:`sim.control`). Each step is 0.1 s. The ego's
    estimate starts at the true pose and is dead-reckoned from noisy wheel-speed and gyro odometry.
    Every ``localization.every_m`` metres (``turn_every_m`` near a turn of the route, when set; or every
    ``every_s`` seconds) a *fix* is due: the observation
    then carries the ground image (rendered at the true pose) and the satellite tile cut around the
    current estimate, and the next action should be a localizer's answer. With ``fusion = "replace"``
    fixes whose confidence is below ``localization.confidence_threshold`` are rejected; the filter
    weighs every fix.

    ## Observation Space
    ``Dict``:
    - ``ground``: ``Box(0, 255, (H, W, 3), uint8)`` RGB ground image (zeros when not rendered, see
      ``images``);
    - ``tile``: ``Box(0, 255, (S, S, 3), uint8)`` north-up satellite tile around the estimate;
    - ``tile_center``: ``Box((2,), float64)`` [m] world point at the tile centre;
    - ``tile_m_per_px``: ``Box((1,), float64)`` [m/px];
    - ``prior``: ``Box((3,), float64)`` current estimate (x [m], y [m], yaw [rad]);
    - ``odometry``: ``Box((3,), float64)`` measured since the last step (forward [m], left [m],
      yaw [rad]) in the vehicle frame;
    - ``fix_due``: ``Discrete(2)``;
    - ``intrinsics``: ``Box((6,), float64)`` the ground camera's (fx, fy, cx, cy [px], width, height [px]);
    - ``mount``: ``Box((5,), float64)`` its mount on the vehicle (forward, left, height [m], pitch, roll
      [rad]);
    - ``time_s``: ``Box((1,), float64)`` the simulation time [s];
    - ``prior_range``: ``Box((2,), float64)`` the widths the truth lies within around ``prior``: search
      range [m] (east and north, full width) and rotation range [deg] (full width).
    :meth:`CrossViewLoopEnv.query` turns an observation with a fix due into the :class:`interfaces.Query`
    a localizer takes, from these fields alone.

    ## Action Space
    ``Box((4,), float32)``: (dx [m], dy [m], dyaw [rad], confidence [0, 1]) — the fix as a
    correction of ``prior`` in the world frame. Ignored when no fix is due.
    With ``localization.fusion = "filter"`` the action is a ``Dict``: ``fix`` (that ``Box``) and
    ``prob``, ``Box(0, 1, (S, S), float32)``, the localizer's probability map on the observation's
    tile grid (all zeros: no map, the filter then weighs a Gaussian around the fix).

    ## Rewards
    Minus the position error of the estimate [m] after the step.

    ## Starting State
    A route of ``route.length_m`` planned from the seed; SUMO (and its traffic) seeded from it too.

    ## Episode End
    Terminated when the ego reaches the end of its route, or, with ``control.mode = "closed"``, when
    it leaves the road; truncated after ``max_steps`` (if given).

    ## Info
    ``true_pose``, ``estimate``, ``odometry_only`` (x, y, yaw), ``longitudinal_m``, ``lateral_m``,
    ``heading_deg`` (errors of the estimate in the true vehicle frame; lateral > 0 when the estimate
    lies left of the truth), the same prefixed ``odometry_`` for the fix-free track, ``position_m``,
    ``distance_m``, ``time_s``, ``fix_applied`` and the ``tile_geo`` of the observation; in closed
    control also ``control``: ``lane_offset_m`` (the truth's offset from the route's lane centre, + left),
    ``lane_departure``, ``off_road``, ``collision`` (this step) and ``route_progress_m``.

    ## Arguments
    ``scenario``, a :class:`sim.scenario.Scenario` (``scenarios.load_scenario("default")``, with any changes
    made before: ``.with_world(spec)``, ``.replace(route={"length_m": 300.0})``); ``images`` ("always" or
    "on_fix": render only when a fix is due, for speed); ``max_steps``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: Scenario, images: str = "always", max_steps: int | None = None,
                 render_mode: str | None = None):
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a sim.scenario.Scenario (scenarios.load_scenario(name) reads "
                            f"one), not {type(scenario).__name__}")
        sc = scenario
        if images not in ("always", "on_fix"):
            raise ValueError(f"images={images!r} must be 'always' or 'on_fix'")
        self.scenario = sc
        self.core = LoopCore(sc, images=images)
        self.max_steps = max_steps
        self.render_mode = render_mode
        K = self.core.camera.K
        S = sc.sensors.tile_px
        box = lambda n: spaces.Box(-BIG, BIG, (n,), np.float64)  # noqa: E731
        self.observation_space = spaces.Dict({
            "ground": spaces.Box(0, 255, (K.height, K.width, 3), np.uint8),
            "tile": spaces.Box(0, 255, (S, S, 3), np.uint8),
            "tile_center": box(2), "tile_m_per_px": spaces.Box(0.0, 10.0, (1,), np.float64),
            "prior": box(3), "odometry": box(3), "fix_due": spaces.Discrete(2),
            "intrinsics": box(6), "mount": box(5), "prior_range": box(2), "time_s": box(1)})
        fix_box = spaces.Box(np.array([-1000, -1000, -math.pi, 0], np.float32),
                             np.array([1000, 1000, math.pi, 1], np.float32))
        self.with_map = sc.localization.fusion is FusionMode.FILTER
        # With a map, also the localizer's smoothing for it (Fix.map_sigma_m; 0: the filter's own).
        self.action_space = spaces.Dict({"fix": fix_box, "prob": spaces.Box(0.0, 1.0, (S, S), np.float32),
                                         "map_sigma_m": spaces.Box(0.0, 10.0, (1,), np.float32)}) \
            if self.with_map else fix_box
        self._last: Observation | None = None
        self._steps = 0
        cam = self.core.camera
        m = cam.mount
        self._intrinsics = np.array([K.fx, K.fy, K.cx, K.cy, K.width, K.height], np.float64)
        self._mount = np.array([m.forward_m, m.left_m, m.height_m, m.pitch_rad, m.roll_rad], np.float64)
        self._prior_range = np.array([sc.prior.search_range_m, sc.prior.rotation_noise_for(sc.localization.fusion)])

    def _obs(self, o: Observation) -> dict:
        sp = self.observation_space
        ground = o.ground.image if o.ground is not None else np.zeros(sp["ground"].shape, np.uint8)
        tile = o.tile if o.tile is not None else np.zeros(sp["tile"].shape, np.uint8)
        geo = o.tile_geo
        centre = np.asarray(geo.center_xy if geo else o.prior.xy, np.float64)
        return {"ground": ground, "tile": tile, "tile_center": centre,
                "tile_m_per_px": np.array([geo.m_per_px if geo else self.scenario.sensors.tile_m_per_px]),
                "prior": np.array([o.prior.xy[0], o.prior.xy[1], o.prior.yaw_rad]),
                "odometry": o.odometry.as_array(), "fix_due": int(o.fix_due),
                "intrinsics": self._intrinsics.copy(), "mount": self._mount.copy(),
                "prior_range": self._prior_range.copy(), "time_s": np.array([o.time_s])}

    @staticmethod
    def query(obs: dict) -> Query:
        """The localizer query of an observation (``obs["fix_due"]`` set): what a gym user hands a localizer."""
        fx, fy, cx, cy, w, h = obs["intrinsics"]
        fwd, left, height, pitch, roll = obs["mount"]
        S = obs["tile"].shape[0]
        geo = frames.TileGeoref(tuple(map(float, obs["tile_center"])), float(obs["tile_m_per_px"][0]), S, S)
        prior = obs["prior"]
        return Query(obs["ground"], obs["tile"], geo, prior[:2].copy(), float(prior[2]),
                     frames.Intrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy)),
                     frames.CameraMount(float(fwd), float(left), float(height), float(pitch), float(roll)),
                     float(obs["prior_range"][0]), float(obs["prior_range"][1]), float(obs["time_s"][0]))

    def _info(self, o: Observation, info: StepInfo) -> dict:
        d = info.as_dict()
        d["tile_geo"] = o.tile_geo
        return d

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        o, info = self.core.reset(self.np_random)
        self._last, self._steps = o, 0
        return self._obs(o), self._info(o, info)

    def make_action(self, correction, prob: np.ndarray | None = None, map_sigma_m: float | None = None):
        """The action for a fix: ``correction`` (dx, dy, dyaw, confidence), plus the map and the
        localizer's smoothing for it (None: the filter's own) where the action space takes one."""
        a = np.asarray(correction, np.float32)
        if not self.with_map:
            return a
        S = self.scenario.sensors.tile_px
        m = np.zeros((S, S), np.float32) if prob is None else np.clip(np.asarray(prob, np.float32), 0.0, 1.0)
        return {"fix": a, "prob": m, "map_sigma_m": np.array([map_sigma_m or 0.0], np.float32)}

    def step(self, action):
        prob = sigma = None
        if self.with_map:
            prob = np.asarray(action["prob"], np.float32)
            prob = prob if prob.any() else None
            sigma = float(np.asarray(action.get("map_sigma_m", 0.0)).reshape(-1)[0]) or None
            action = action["fix"]
        a = np.asarray(action, dtype=np.float64)
        fix = None
        if self._last is not None and self._last.fix_due:
            p = self._last.prior
            fix = Fix(p.xy + a[:2], float(frames.wrap_pi(p.yaw_rad + a[2])), float(a[3]), prob,
                      tile_geo=self._last.tile_geo, map_sigma_m=sigma)
        o, info, done = self.core.step(fix)
        self._last = o
        self._steps += 1
        truncated = self.max_steps is not None and self._steps >= self.max_steps and not done
        return self._obs(o), -info.position_error_m, bool(done), bool(truncated), self._info(o, info)

    def render(self):
        if self._last is None or self._last.ground is None:
            return np.zeros(self.observation_space["ground"].shape, np.uint8)
        return self._last.ground.image

    def close(self):
        self.core.close()
