"""Closed-control mode: the ego steers by its *estimated* pose; the true vehicle moves accordingly.

The route's lane centreline (one rightmost-possible lane per edge, joined through SUMO's internal
junction lanes) becomes a chain of highway-env lanes (``PolyLaneFixedWidth``, one per piece, in
highway-env's mirrored frame through :mod:`frames`). Each step:

1. highway-env's ``ControlledVehicle`` is placed at the estimate (with the wheel-odometry speed); its
   speed controller (``speed_control``) gives the acceleration, toward the route's speed limited in
   curves (lateral acceleration) and by SUMO's view ahead (leader gap, red traffic lights), and its
   steering law, on a reference of the whole chain (:meth:`RouteFollower.steering`), the steering angle;
2. highway-env's kinematic bicycle model (``Vehicle.step``) moves the *true* vehicle with them;
3. the caller places SUMO's ego at the true pose (``moveToXY``), so that traffic reacts to it.

Events are measured on the truth: lateral offset from the lane centre, lane departures (a wheel
over the lane's edge), leaving the road (the vehicle's centre over a non-road material of the
world raster: ends the episode) and collisions with traffic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import frames
from sim import geometry2d as g2
from sim.materials import Mat
from sim.network import RoadNetwork
from sim.traffic import Route

ROAD_MATERIALS = (Mat.ASPHALT, Mat.PATCH, Mat.CRACK, Mat.WHITE, Mat.YELLOW)
CAR_LENGTH_M, CAR_WIDTH_M = 5.0, 1.8  # SUMO's default passenger car
# highway-env's bicycle model turns about its LENGTH (axles at +-LENGTH / 2 from the centre); a car
# 5 m long has a wheelbase of about 2.8 m. With the whole 5 m as the wheelbase its side slip in the tight
# junction arcs (radius ~6 m) is ~26 deg, the heading controller (which steers the body, not the
# direction of motion) runs 0.6-0.9 m wide there and leaves the junction off the lane centre.
WHEELBASE_M = 2.8


def route_lane_pieces(net: RoadNetwork, route: Route) -> tuple[list[np.ndarray], list[bool], float]:
    """The route's lane centreline as pieces (lane, junction lane, lane, ...) in world metres, whether
    each piece lies inside a junction, and the lane width. Per edge the lowest-index (rightmost) lane
    that connects to the next edge."""
    import sumolib

    sn = sumolib.net.readNet(str(net.net_file), withInternal=True)
    edges = [sn.getEdge(e) for e in route.edges]
    pieces: list[tuple[np.ndarray, bool]] = []
    width = 3.2
    for i, e in enumerate(edges):
        nxt = edges[i + 1] if i + 1 < len(edges) else None
        conns = sorted(e.getConnections(nxt), key=lambda c: c.getFromLane().getIndex()) if nxt is not None else []
        lane = conns[0].getFromLane() if conns else e.getLane(0)
        width = float(lane.getWidth())
        pieces.append((np.asarray(lane.getShape(), float)[:, :2], False))
        if conns:
            via = conns[0].getViaLaneID()
            while via:
                vl = sn.getLane(via)
                pieces.append((np.asarray(vl.getShape(), float)[:, :2], True))
                out = [c for c in vl.getOutgoing() if c.getViaLaneID()]
                via = out[0].getViaLaneID() if out else ""
    cleaned, internal = [], []
    for p, junction in pieces:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 0.05])
        p = p[keep]
        if len(p) >= 2:
            cleaned.append(p)
            internal.append(junction)
    return cleaned, internal, width


def route_turn_points(pieces: list[np.ndarray], internal: list[bool], min_turn_deg: float) -> np.ndarray:
    """Points (world metres, at most 1 m apart) of the route's junction interiors whose heading change
    (from the lane before to the lane after) is at least ``min_turn_deg``; shape (N, 2), N = 0 without any.
    ``pieces`` and ``internal`` as :func:`route_lane_pieces` returns them."""
    out, k = [], 0
    while k < len(pieces):
        if not internal[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(pieces) and internal[j + 1]:
            j += 1
        before, after = pieces[max(k - 1, 0)], pieces[min(j + 1, len(pieces) - 1)]
        d0, d1 = before[-1] - before[-2], after[1] - after[0]
        turn = frames.wrap_pi(math.atan2(d1[1], d1[0]) - math.atan2(d0[1], d0[0]))
        if abs(math.degrees(turn)) >= min_turn_deg:
            out += [np.vstack([g2.resample(p, 1.0)[0], p[-1:]]) for p in pieces[k:j + 1]]
        k = j + 1
    return np.concatenate(out) if out else np.zeros((0, 2))


@dataclass
class ControlEvents:
    lane_departures: int = 0  # times a wheel went over the lane edge outside junctions (counted on entry)
    departed_steps: int = 0  # steps spent so
    collisions: int = 0  # times the ego's box started to overlap another vehicle's
    off_road: bool = False
    lateral_m: list = field(default_factory=list)  # per step, truth's offset from the lane centre (+ left)
    # One record per lane departure (see ``departure``): where it began, the estimate's error there, the
    # junction before it; its steps and its worst offset grow while it lasts.
    departures: list = field(default_factory=list)

    def departure(self, onset: bool, offset_m: float, distance_m: float, **where) -> None:
        """Count a departed step (the truth ``offset_m`` off its lane centre, ``distance_m`` driven); ``onset``
        starts a new record from ``where``: route_progress_m, the estimate's longitudinal_m / lateral_m /
        heading_deg errors (frames.pose_errors), after_junction_m and junction_turn_deg
        (RouteFollower.junction_before). A record's ``distance_m`` is where it began, ``until_m`` its last step."""
        self.lane_departures += int(onset)
        self.departed_steps += 1
        if onset:  # a departure's first step (the loop's flag starts each episode clear)
            self.departures.append({"distance_m": float(distance_m),
                                    **{k: float(v) if v is not None else None for k, v in where.items()},
                                    "steps": 0, "max_offset_m": 0.0})
        d = self.departures[-1]
        d["steps"] += 1
        d["until_m"] = float(distance_m)
        if abs(offset_m) > abs(d["max_offset_m"]):
            d["max_offset_m"] = float(offset_m)

    def as_dict(self) -> dict:
        lat = np.abs(np.asarray(self.lateral_m, float))
        return {"lane_departures": self.lane_departures, "departed_steps": self.departed_steps,
                "collisions": self.collisions, "off_road": self.off_road, "departures": list(self.departures),
                "lane_offset_m": {"median": float(np.median(lat)) if lat.size else float("nan"),
                                  "p95": float(np.percentile(lat, 95)) if lat.size else float("nan"),
                                  "max": float(lat.max()) if lat.size else float("nan")}}


class RouteFollower:
    """highway-env's controllers and bicycle model on the route's lane chain (see the module doc)."""

    A_LAT_MPS2 = 2.0  # lateral acceleration allowed in curves
    DECEL_MPS2 = 3.0  # comfortable braking for leaders and red lights
    # Brake hold: asked to stop and slower than this, the car stands still. Without it the speed
    # controller (on the wheel odometry's 0 m/s) crept the truth on at under 1 mm/s, below the wheel
    # encoders' resolution, with the steering at full lock (highway-env's steering divides by the
    # speed): the car turned 0.03 deg/s while the odometry said it stood, and a 20 s red light left the
    # filter (whose heading a stop holds: sim.fusion) 0.7 deg off.
    HOLD_MPS = 0.1
    LOOKAHEAD_S = 0.3  # the steering's reference heading this far ahead along the chain (see steering)
    KAPPA_HALF_M = 2.0  # the path's curvature for the side slip: its heading change over +-this
    TANGENT_HALF_M = 1.0  # the path's heading: its chord over +-this (see steering)
    # The sine of the largest side slip of highway-env's bicycle model: at full lock (60 deg), atan(tan(60 deg) / 2).
    SLIP_MAX = math.sin(math.atan(0.5 * math.tan(math.pi / 3)))

    def __init__(self, pieces: list[np.ndarray], lane_width_m: float, dt_s: float = 0.1,
                 internal: list[bool] | None = None) -> None:
        from highway_env.road.lane import PolyLaneFixedWidth
        from highway_env.road.road import Road
        from highway_env.road.road import RoadNetwork as HwNetwork

        self.dt_s, self.lane_width_m = dt_s, lane_width_m
        self.internal = list(internal) if internal is not None else [False] * len(pieces)
        hw = HwNetwork()
        self.lanes = []
        for i, p in enumerate(pieces):
            lane = PolyLaneFixedWidth([tuple(q) for q in frames.xy_world_from_highway_env(p)], width=lane_width_m)
            hw.add_lane(f"n{i}", f"n{i + 1}", lane)
            self.lanes.append(lane)
        self.road = Road(network=hw)
        self.offsets = np.concatenate([[0.0], np.cumsum([ln.length for ln in self.lanes])])  # piece starts [m]
        self.length_m = float(self.offsets[-1])

    def _index(self, k: int) -> tuple[str, str, int]:
        return (f"n{k}", f"n{k + 1}", 0)

    def _advance(self, k: int, pos_hw: np.ndarray) -> int:
        while k < len(self.lanes) - 1 and self.lanes[k].local_coordinates(pos_hw)[0] >= self.lanes[k].length:
            k += 1
        return k

    def reset(self, xy, yaw_rad: float, speed_mps: float, target_speed_mps: float) -> None:
        from highway_env.vehicle.controller import ControlledVehicle
        from highway_env.vehicle.kinematics import Vehicle

        pos = frames.xy_world_from_highway_env(np.asarray(xy, float))
        heading = float(frames.yaw_from_highway_env(yaw_rad))  # the mirror is its own inverse
        self.truth = Vehicle(None, pos, heading, speed_mps)  # no road: its lane is tracked here
        self.truth.LENGTH = WHEELBASE_M  # the kinematics' length; the box for events is CAR_LENGTH_M
        self.ctrl = ControlledVehicle(self.road, pos.copy(), heading, speed_mps, target_lane_index=self._index(0),
                                      target_speed=target_speed_mps)
        self.ctrl.LENGTH = WHEELBASE_M  # its steering uses the same model
        self.k_est = self.k_true = 0
        self.target_speed_mps = target_speed_mps

    # -- one step ----------------------------------------------------------------------------------
    def curve_speed(self, k: int, lon: float) -> float:
        """Speed that keeps the lateral acceleration under A_LAT over the next 30 m of the chain."""
        s0 = self.offsets[k] + lon
        heads = [self._heading_at(s0 + d) for d in (0.0, 10.0, 20.0, 30.0)]
        kappa = max(abs(frames.wrap_pi(b - a)) / 10.0 for a, b in zip(heads, heads[1:]))
        return math.sqrt(self.A_LAT_MPS2 / max(kappa, 1e-4))

    def steering(self, s: float, lat: float) -> float:
        """highway-env's lateral control (``ControlledVehicle.steering_control``: lateral offset -> heading
        reference -> heading rate -> steering angle, its gains) with three changes for the route's tight
        junction arcs:

        - the reference heading is the chain's (across its pieces: highway-env's looks along the current
          piece only) ``LOOKAHEAD_S`` ahead: its own 0.1 s plus the 0.2 s of steady heading error its
          proportional heading loop needs to turn at the path's rate (``TAU_HEADING``);
        - the reference is for the direction of motion: the body's heading is the path's minus the side
          slip the bicycle model has on an arc of the path's curvature (``asin(kappa * L / 2)``, within
          what full lock gives; highway-env steers the body onto the path's heading, and the car cuts
          the corner);
        - headings are the chain's chords over +-``TANGENT_HALF_M`` (:meth:`_tangent_at`), not the
          heading of its 1 m samples: those step at every sample, and the curvature from them swung
          the car 0.4-0.5 m wide out of some tight right turns.

        (Its worst lane offset fed the truth, against the plain law: docs/findings.md.)

        ``s``, ``lat``: the estimate's distance along the chain and offset from its piece's centre
        (highway-env's frame)."""
        c = self.ctrl
        v = max(float(c.speed), 1e-3)
        kappa = frames.wrap_pi(self._tangent_at(s + self.KAPPA_HALF_M) - self._tangent_at(s - self.KAPPA_HALF_M)) \
            / (2.0 * self.KAPPA_HALF_M)
        slip = math.asin(float(np.clip(0.5 * c.LENGTH * kappa, -self.SLIP_MAX, self.SLIP_MAX)))
        heading_cmd = math.asin(float(np.clip(-c.KP_LATERAL * lat / v, -1.0, 1.0)))
        ref = self._tangent_at(s + v * self.LOOKAHEAD_S) - slip + float(np.clip(heading_cmd, -math.pi / 4, math.pi / 4))
        rate = c.KP_HEADING * frames.wrap_pi(ref - c.heading)
        beta = math.asin(float(np.clip(0.5 * c.LENGTH / v * rate, -1.0, 1.0)))
        return float(np.clip(math.atan(2.0 * math.tan(beta)), -c.MAX_STEERING_ANGLE, c.MAX_STEERING_ANGLE))

    def _piece(self, s: float) -> int:
        """The index of the chain's piece that holds ``s`` (the first or last beyond the chain)."""
        return int(np.clip(np.searchsorted(self.offsets, s, side="right") - 1, 0, len(self.lanes) - 1))

    def _point_at(self, s: float) -> np.ndarray:
        """The chain's point ``s`` metres along it (highway-env frame; linear within its pieces)."""
        k = self._piece(s)
        return np.asarray(self.lanes[k].curve(float(s - self.offsets[k])), float)

    def _tangent_at(self, s: float) -> float:
        """The chain's heading at ``s`` as the chord over +-TANGENT_HALF_M (highway-env frame)."""
        d = self._point_at(s + self.TANGENT_HALF_M) - self._point_at(s - self.TANGENT_HALF_M)
        return math.atan2(float(d[1]), float(d[0]))

    def _heading_at(self, s: float) -> float:
        k = self._piece(s)
        return float(self.lanes[k].heading_at(float(np.clip(s - self.offsets[k], 0.0, self.lanes[k].length))))

    def step(self, est_xy, est_yaw_rad: float, measured_speed_mps: float, stop_in_m: float | None = None):
        """Control on the estimate, move the truth; returns the true (xy, yaw [rad], speed [m/s])."""
        c = self.ctrl
        c.position = frames.xy_world_from_highway_env(np.asarray(est_xy, float))
        c.heading = float(frames.yaw_from_highway_env(est_yaw_rad))
        c.speed = float(measured_speed_mps)
        self.k_est = self._advance(self.k_est, c.position)
        lon, lat = self.lanes[self.k_est].local_coordinates(c.position)
        v = min(self.target_speed_mps, self.curve_speed(self.k_est, lon))
        if stop_in_m is not None:
            v = min(v, math.sqrt(2.0 * self.DECEL_MPS2 * max(stop_in_m, 0.0)))
        t = self.truth
        if v < self.HOLD_MPS and t.speed < self.HOLD_MPS:  # brake hold (see HOLD_MPS)
            t.speed = 0.0
            return self.true_pose()
        action = {"steering": self.steering(self.offsets[self.k_est] + lon, lat),
                  "acceleration": float(np.clip(c.speed_control(v), -2.0 * self.DECEL_MPS2, 2.0))}
        t.act(action)
        t.step(self.dt_s)
        t.speed = max(0.0, t.speed)
        return self.true_pose()

    def true_pose(self):
        t = self.truth
        return frames.xy_world_from_highway_env(np.asarray(t.position, float)), \
            float(frames.wrap_pi(frames.yaw_from_highway_env(t.heading))), float(t.speed)

    def truth_on_route(self) -> tuple[float, float]:
        """(distance along the chain [m], offset from the lane centre [m], + left in the world)."""
        pos = np.asarray(self.truth.position, float)
        self.k_true = self._advance(self.k_true, pos)
        lon, lat = self.lanes[self.k_true].local_coordinates(pos)
        return float(self.offsets[self.k_true] + lon), -float(lat)  # highway-env's lateral is mirrored

    def departed(self, lateral_m: float) -> bool:
        """A wheel over the lane's edge, on a lane piece (junction interiors have no lane to leave)."""
        return not self.internal[self.k_true] and abs(lateral_m) > 0.5 * (self.lane_width_m - CAR_WIDTH_M)

    def junction_before(self, s: float) -> tuple[float, float] | None:
        """The last junction interior the chain has entered by ``s``: (metres from its exit to ``s``, negative
        inside it; the chain's heading change across it [deg], + left), or None before the first."""
        ks = [k for k in range(len(self.lanes)) if self.internal[k] and self.offsets[k] <= s]
        if not ks:
            return None
        k = ks[-1]
        a, b = self.offsets[k], self.offsets[k + 1]
        turn = frames.wrap_pi(self._tangent_at(b + self.TANGENT_HALF_M) - self._tangent_at(a - self.TANGENT_HALF_M))
        return float(s - b), -math.degrees(float(turn))  # highway-env's headings are mirrored

    def reached_end(self, progress_m: float) -> bool:
        """Has the truth, ``progress_m`` along the chain (from :meth:`truth_on_route`), reached its end?"""
        return progress_m >= self.length_m - 1.0


def on_road(world, xy) -> bool:
    """True where the world's material raster under ``xy`` is road surface."""
    u, v = np.round(world.raster.uv_from_xy(np.asarray(xy, float))).astype(int)
    H, W = world.mats.shape
    if not (0 <= u < W and 0 <= v < H):
        return False
    return int(world.mats[v, u]) in ROAD_MATERIALS


def collides(xy, yaw_rad: float, boxes: np.ndarray) -> bool:
    """Does the ego's box overlap any of ``boxes`` [K, 5] (x, y, yaw, length, width)?"""
    from highway_env.utils import rotated_rectangles_intersect

    ego = (np.asarray(xy, float), CAR_LENGTH_M, CAR_WIDTH_M, float(yaw_rad))
    for x, y, yaw, length, width in boxes:
        if (x - xy[0]) ** 2 + (y - xy[1]) ** 2 > 100.0:
            continue
        if rotated_rectangles_intersect(ego, (np.array([x, y]), length, width, yaw)):
            return True
    return False
