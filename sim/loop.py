"""The closed loop's pure core: SUMO motion -> drifting odometry -> estimate -> sensors -> fixes.

:class:`LoopCore` knows nothing of gymnasium (that adapter is :mod:`sim.env`) nor of localizers: when a
fix is due, :meth:`LoopCore.query` is the request (an :class:`interfaces.Query`, without the truth), the
benchmark runner asks a localizer and hands its :class:`interfaces.Fix` back to :meth:`LoopCore.step`.
Each step returns a typed :class:`StepInfo` (truth, estimate, errors, the fix's own error); observers
(:class:`LoopObserver`, e.g. the fusion log of :mod:`benchmarks.replay`) are called at every reset,
odometry prediction and accepted fix.

Per step (0.1 s of SUMO): the previous step's fix, if one was due and is confident enough, updates
the estimate through the scenario's fusion (:mod:`sim.fusion`: replace it, or weigh a particle
filter with the fix's probability map); SUMO advances; the odometry measures the true motion and
the increment predicts the estimate and moves a fix-free odometry-only track (the in-run baseline);
a fix becomes due every ``every_m`` metres of odometry distance (``turn_every_m`` near the route's
turns, when set) or ``every_s`` seconds; the ground camera renders at the true pose and the
satellite tile is cut around the *estimate*.

The tile's centre is the estimate rounded to a world grid of ``sensors.tile_snap_m`` (0.8 m: a
multiple of the seed's read-out cells, the classical matcher's and the tile's pixels). Every
localizer's map has its cells on the tile's grid, and a sub-cell peak refinement locks toward
cell centres; with the tile centred on the estimate itself, those centres sit at the estimate, so
fixes are pulled toward it, which the filter, weighing each fix as new evidence, counts twice
(measured: docs/findings.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

import frames
from errors import RouteError
from interfaces import Fix, Pose, Query
from sim import scene
from sim.fusion import FusionMode, ParticleFilter, make_fusion
from sim.odometry import OdometrySensor, OdometryStep, apply_increment, odometry_params, true_motion, true_sideslip_mps
from sim.scenario import ControlMode, Scenario
from sim.sensors import GroundFrame
from sim.traffic import EgoState, Route, TrafficSim, plan_route, route_from_edges
from sim.world import World


@dataclass
class Observation:
    ground: GroundFrame | None  # None when images are rendered on fixes only and none is due
    tile: np.ndarray | None
    tile_geo: frames.TileGeoref | None
    prior: Pose  # the current estimate (what a fix starts from)
    odometry: OdometryStep  # measured since the previous step
    fix_due: bool
    time_s: float = 0.0  # simulation time of this observation [s]


@dataclass
class StepInfo:
    """Ground truth and errors after a step (errors in the true vehicle frame, see frames)."""

    time_s: float
    truth: Pose
    estimate: Pose
    odometry_only: Pose
    distance_m: float  # true distance along the route
    errors: tuple[float, float, float]  # (longitudinal m, lateral m, heading deg) of the estimate
    odometry_errors: tuple[float, float, float]
    fix_applied: bool | None = None  # None: no fix this step; True: accepted; False: rejected
    control: dict | None = None  # closed-control mode: lane_offset_m, lane_departure, off_road, collision
    # The answered fix's own error (longitudinal m, lateral m, heading deg) against the truth when it was
    # asked for, before fusion; None on steps without a fix.
    fix_error: tuple[float, float, float] | None = None
    # Whether that truth lay near a turn of the route (within ``localization.turn_within_m`` of a junction
    # interior that turns by ``turn_min_deg`` or more); None on steps without a fix.
    fix_near_turn: bool | None = None

    @property
    def position_error_m(self) -> float:
        return float(np.hypot(self.errors[0], self.errors[1]))

    def as_dict(self) -> dict:
        lon, lat, head = self.errors
        blon, blat, bhead = self.odometry_errors
        return {"time_s": self.time_s, "true_pose": [*map(float, self.truth.xy), self.truth.yaw_rad],
                "estimate": [*map(float, self.estimate.xy), self.estimate.yaw_rad],
                "odometry_only": [*map(float, self.odometry_only.xy), self.odometry_only.yaw_rad],
                "distance_m": self.distance_m, "longitudinal_m": lon, "lateral_m": lat, "heading_deg": head,
                "position_m": self.position_error_m, "odometry_longitudinal_m": blon, "odometry_lateral_m": blat,
                "odometry_heading_deg": bhead, "fix_applied": self.fix_applied,
                **({"control": self.control} if self.control is not None else {}),
                **({"fix_error": self.fix_error, "fix_near_turn": self.fix_near_turn}
                   if self.fix_error is not None else {})}


class LoopObserver:
    """Called by :class:`LoopCore` at each episode's reset (with its fusion, just reset), at each odometry
    prediction (the increment and its duration [s]) and with each fix the fusion takes. No-ops here:
    subclasses override what they need."""

    def on_reset(self, fusion) -> None:
        pass

    def on_predict(self, inc: OdometryStep, dt_s: float) -> None:
        pass

    def on_update(self, fix: Fix) -> None:
        pass


@dataclass
class FixCounts:
    attempted: int = 0
    accepted: int = 0
    rejected: int = 0


@dataclass
class LoopCore:
    """One scenario's world, sensors and an episode at a time. ``images``: "always" or "on_fix"."""

    scenario: Scenario
    world: World | None = None
    images: str = "always"
    counts: FixCounts = field(default_factory=FixCounts)
    observers: list = field(default_factory=list)  # LoopObserver instances
    # A stored route (edge ids) every episode drives instead of one planned from its seed (traffic still
    # follows the seed); None: planned.
    route_edges: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        sc = self.scenario
        if self.world is None:
            self.world, self.camera, self.satellite = scene.scene(sc.world, sc.sensors.camera, sc.ground, sc.satellite)
        else:
            self.camera, self.satellite = scene.cameras(self.world, sc.sensors.camera, sc.ground, sc.satellite)
        self.sim: TrafficSim | None = None
        self.route: Route | None = None
        self.events = None  # closed control's ControlEvents of the episode (None in open control)
        self.dt_s = 0.1

    # -- episode -------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> tuple[Observation, StepInfo]:
        sc = self.scenario
        self._rng = rng
        if self.route_edges is None:
            self.route = plan_route(self.world.network, sc.route.length_m, rng)
        else:
            # The seed's plan is drawn all the same, so that the episode's later draws (traffic, odometry) are
            # those of the seed: a run's stored route with its seed is that run again.
            try:
                plan_route(self.world.network, sc.route.length_m, rng)
            except RouteError:
                pass
            self.route = route_from_edges(self.world.network, self.route_edges)
        if self.sim is not None:
            self.sim.close()
        self.sim = TrafficSim(self.world.network, self.route, seed=int(rng.integers(2**31 - 1)),
                              density=sc.traffic.density_per_lane_km, step_length_s=self.dt_s,
                              ego_speed_mps=sc.route.speed_mps)
        params = odometry_params(sc.odometry.preset)
        self.odometry = OdometrySensor(params, np.random.default_rng(rng.integers(2**63)))
        self.odometry.reset()
        ego = self.sim.ego()
        self._ego = ego
        self.closed = sc.control.mode is ControlMode.CLOSED
        self.follower, self.events, self._departed, self._colliding = None, None, False, False
        loc = sc.localization
        from sim.control import route_lane_pieces, route_turn_points

        pieces, internal, width = route_lane_pieces(self.world.network, self.route)
        # The route's turns: where fixes come every turn_every_m (see step) and what a fix is counted near.
        self._turn_xy = route_turn_points(pieces, internal, loc.turn_min_deg)
        if self.closed:
            from sim.control import ControlEvents, RouteFollower

            self.follower = RouteFollower(pieces, width, self.dt_s, internal)
            self.follower.reset(ego.xy, ego.yaw_rad, 0.0, sc.route.speed_mps)
            self.events = ControlEvents()
            self._distance_m = 0.0
        self.fusion = make_fusion(sc.localization.fusion, params, sc.localization.particles,
                                  sc.prior.rotation_noise_for(sc.localization.fusion))
        # Only the filter draws from the episode's stream (replace-mode episodes stay as they were).
        frng = np.random.default_rng(rng.integers(2**63)) if sc.localization.fusion is FusionMode.FILTER \
            else None
        self.fusion.reset(Pose(ego.xy.copy(), ego.yaw_rad), frng)
        for o in self.observers:
            o.on_reset(self.fusion)
        self.estimate = self.fusion.pose  # the start pose is known
        self.odometry_only = self.estimate.copy()
        self.counts = FixCounts()
        self._tile_geo, self._last_inc, self._control = None, None, None
        self._since_fix_m, self._since_fix_s = 0.0, 0.0
        self.fix_due = False
        zero = OdometryStep(0.0, 0.0, 0.0)
        return self._observe(zero), self._info(None)

    def query(self, obs: Observation) -> Query:
        """The fix request of an observation with a fix due: its ground image and tile, the prior (the
        estimate), the camera, the prior's stated widths and the sim time; never the truth."""
        if not obs.fix_due or obs.ground is None:
            raise ValueError("no fix is due at this observation")
        sc = self.scenario
        return Query(obs.ground.image, obs.tile, obs.tile_geo, obs.prior.xy.copy(), float(obs.prior.yaw_rad),
                     self.camera.K, self.camera.mount, sc.prior.search_range_m,
                     sc.prior.rotation_noise_for(sc.localization.fusion), time_s=obs.time_s)

    def particles_xy(self) -> np.ndarray | None:
        """The particle filter's particle positions [n, 2] m (None under replace)."""
        return self.fusion.xy if isinstance(self.fusion, ParticleFilter) else None

    def step(self, fix: Fix | None) -> tuple[Observation, StepInfo, bool]:
        """Advance one step. ``fix`` answers the previous observation's due fix (its map, if any, on
        that observation's tile grid, which the core fills in as ``tile_geo`` where the fix has none).

        Returns (observation, info, done); done once the ego has reached the end of its route (or, in
        closed control, has left the road).
        """
        applied = fix_error = near_turn = None
        if self.fix_due and fix is not None:
            ego = self._ego  # the truth when the fix was asked for
            fix_error = tuple(float(e) for e in frames.pose_errors(fix.xy, fix.yaw_rad, ego.xy, ego.yaw_rad))
            near_turn = self._near_turn(ego.xy)
            self.counts.attempted += 1
            # Replace gates on the confidence; the filter weighs every fix by its map (a map that is long
            # along the road carries the lateral position even when its peak is weak; see sim.fusion).
            if self.scenario.localization.fusion is FusionMode.FILTER or \
                    fix.confidence >= self.scenario.localization.confidence_threshold:
                if fix.prob is not None and fix.tile_geo is None:
                    fix = dataclasses.replace(fix, tile_geo=self._tile_geo)
                self.fusion.update(fix)
                for o in self.observers:
                    o.on_update(fix)
                self.estimate = self.fusion.pose
                self.counts.accepted += 1
                applied = True
            else:
                self.counts.rejected += 1
                applied = False
        if self.fix_due:
            self._since_fix_m, self._since_fix_s = 0.0, 0.0
        prev = self._ego
        ego, done = self._drive(prev) if self.closed else self._follow_sumo()
        if ego is None:
            self.fix_due = False
            return (self._observe(OdometryStep(0.0, 0.0, 0.0), render=False),
                    self._info(applied, fix_error, near_turn), True)
        self._ego = ego
        v, w = true_motion(prev.xy, prev.yaw_rad, ego.xy, ego.yaw_rad, self.dt_s)
        side = true_sideslip_mps(prev.xy, prev.yaw_rad, ego.xy, ego.yaw_rad, self.dt_s) if self.closed else 0.0
        inc = self.odometry.measure(v, w, self.dt_s, side)
        self._last_inc = inc
        self.fusion.predict(inc, self.dt_s)
        for o in self.observers:
            o.on_predict(inc, self.dt_s)
        self.estimate = self.fusion.pose
        self.odometry_only = Pose(*apply_increment(self.odometry_only.xy, self.odometry_only.yaw_rad, inc))
        self._since_fix_m += abs(inc.forward_m)
        self._since_fix_s += self.dt_s
        every_m, every_s = self._fix_spacing_m(), self.scenario.localization.every_s
        self.fix_due = (every_m > 0 and self._since_fix_m >= every_m) or \
                       (every_s > 0 and self._since_fix_s >= every_s - 1e-9)
        return self._observe(inc), self._info(applied, fix_error, near_turn), done

    def _fix_spacing_m(self) -> float:
        """The odometry distance between fixes here (0: none by distance): ``every_m``, or ``turn_every_m``
        where the estimate lies within ``turn_within_m`` of a junction interior of the route that turns
        (``turn_min_deg`` or more). In a turn the estimate's along-road error becomes an error across the
        new lane, which the controller then drives; more fixes there give more chances to catch it, though
        the fixes inside the arc itself are the least accurate across the road (docs/findings.md)."""
        loc = self.scenario.localization
        if loc.turn_every_m > 0 and self._near_turn(self.estimate.xy):
            return min(loc.every_m, loc.turn_every_m) if loc.every_m > 0 else loc.turn_every_m
        return loc.every_m

    def _near_turn(self, xy: np.ndarray) -> bool:
        """Whether ``xy`` [m] lies within ``localization.turn_within_m`` of one of the route's turns."""
        if not len(self._turn_xy):
            return False
        d2 = float(np.min(np.sum((self._turn_xy - xy) ** 2, axis=1)))
        return d2 <= self.scenario.localization.turn_within_m ** 2

    def _follow_sumo(self) -> tuple[EgoState | None, bool]:
        """Open control: SUMO drives the ego along its route."""
        return (self.sim.ego(), False) if self.sim.step() else (None, True)

    def _drive(self, prev: EgoState) -> tuple[EgoState | None, bool]:
        """Closed control: steer by the estimate, move the truth, place SUMO's ego there; record events.
        Done at the route's end or when the ego leaves the road."""
        from sim.control import collides, on_road

        inc = self._last_inc  # the wheel odometry's speed is what the controller knows
        v_meas = inc.forward_m / self.dt_s if inc is not None else prev.speed_mps
        xy, yaw, v = self.follower.step(self.estimate.xy, self.estimate.yaw_rad, v_meas, self.sim.ego_stop_distance())
        self.sim.move_ego(xy, yaw, v)
        if not self.sim.step():
            return None, True
        s, lat = self.follower.truth_on_route()
        self._distance_m += float(np.hypot(*(xy - prev.xy)))
        departed = self.follower.departed(lat)
        colliding = collides(xy, yaw, self.sim.traffic_around(15.0).boxes)
        off = not on_road(self.world, xy)
        ev = self.events
        ev.lateral_m.append(lat)
        if departed:
            onset = not self._departed
            where = {}
            if onset:
                est = self.estimate
                e_lon, e_lat, e_head = frames.pose_errors(est.xy, est.yaw_rad, xy, yaw)
                j = self.follower.junction_before(s)
                where = {"route_progress_m": s, "longitudinal_m": e_lon,
                         "lateral_m": e_lat, "heading_deg": e_head, "after_junction_m": j[0] if j else None,
                         "junction_turn_deg": j[1] if j else None}
            ev.departure(onset, lat, self._distance_m, **where)
        ev.collisions += int(colliding and not self._colliding)
        ev.off_road = ev.off_road or off
        self._departed, self._colliding = departed, colliding
        self._control = {"lane_offset_m": lat, "lane_departure": departed, "off_road": off, "collision": colliding,
                         "route_progress_m": s}
        ego = EgoState(self.sim.time_s, xy, yaw, v, self.sim.ego().edge, self._distance_m)
        return ego, off or self.follower.reached_end(s)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    # -- helpers -------------------------------------------------------------------------------
    def _observe(self, inc: OdometryStep, render: bool = True) -> Observation:
        ground = tile = geo = None
        if render and (self.images == "always" or self.fix_due):
            ego: EgoState = self._ego
            ground = self.camera.render(ego.xy, ego.yaw_rad, traffic=self.sim.traffic_around(), rng=self._rng)
            s = self.scenario.sensors
            snap = s.tile_snap_m
            centre = self.estimate.xy if snap <= 0 else np.round(self.estimate.xy / snap) * snap
            tile, geo = self.satellite.tile(centre, s.tile_px, s.tile_m_per_px)
            self._tile_geo = geo
        return Observation(ground, tile, geo, self.estimate.copy(), inc, self.fix_due, float(self._ego.time_s))

    def _info(self, applied, fix_error=None, near_turn=None) -> StepInfo:
        ego = self._ego
        truth = Pose(ego.xy.copy(), ego.yaw_rad)
        err = frames.pose_errors(self.estimate.xy, self.estimate.yaw_rad, truth.xy, truth.yaw_rad)
        berr = frames.pose_errors(self.odometry_only.xy, self.odometry_only.yaw_rad, truth.xy, truth.yaw_rad)
        return StepInfo(
            ego.time_s,
            truth,
            self.estimate.copy(),
            self.odometry_only.copy(),
            ego.distance_m,
            tuple(float(e) for e in err),
            tuple(float(e) for e in berr),
            applied,
            self._control if self.closed else None,
            fix_error,
            near_turn,
        )
