"""SUMO traffic through libsumo, in-process: an ego on a planned route plus background traffic.

libsumo runs one simulation per process: starting a :class:`TrafficSim` closes the one that was
running (which then refuses further calls). Step length 0.1 s; ``--seed`` makes runs identical.
The ego pose is reported at the vehicle's geometric centre (SUMO reports the front bumper; the
conversion happens once, in :mod:`frames`). The ego can be driven by SUMO or moved externally
(``moveToXY``, for the closed-control mode).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import frames
from errors import RouteError, SimulationError
from sim.materials import CAR_COLOURS
from sim.network import RoadNetwork
from sim.paths import sumo_binary
from sim.sensors import TrafficBoxes

EGO = "ego"
LANE_CHANGE_S = 2.0  # how long a lane change takes in SUMO (continuous, not a jump)
_ACTIVE: "TrafficSim | None" = None


@dataclass(frozen=True)
class Route:
    edges: tuple[str, ...]
    length_m: float


def _successors(net: RoadNetwork) -> dict[str, list[str]]:
    """Outgoing edges per edge (from SUMO's connections), U-turns left out."""
    import sumolib

    sn = sumolib.net.readNet(str(net.net_file))
    out: dict[str, list[str]] = {}
    for eid, e in net.edges.items():
        se = sn.getEdge(eid)
        nxt = {c.getTo().getID() for conns in se.getOutgoing().values() for c in conns}
        out[eid] = sorted(n for n in nxt if n in net.edges and net.edges[n].to_node != e.from_node)
    return out


def plan_route(net: RoadNetwork, length_m: float, rng: np.random.Generator, tries: int = 300,
               successors: dict[str, list[str]] | None = None) -> Route:
    """A route of at least ``length_m`` that uses no edge twice (randomised walks, best of ``tries``).

    Raises RouteError naming the longest route found when the network cannot provide the length.
    """
    succ = successors or _successors(net)
    starts = sorted(e for e in net.edges if succ.get(e))
    if not starts:
        raise RouteError("the network has no connected drivable edges to route on")
    best: tuple[float, list[str]] = (0.0, [])
    for _ in range(tries):
        e = starts[int(rng.integers(len(starts)))]
        path, used, total = [e], {e}, net.edges[e].length_m
        while total < length_m:
            options = [n for n in succ.get(path[-1], []) if n not in used]
            if not options:
                break
            e = options[int(rng.integers(len(options)))]
            path.append(e)
            used.add(e)
            total += net.edges[e].length_m
        if total > best[0]:
            best = (total, path)
        if total >= length_m:
            return Route(tuple(path), float(total))
    raise RouteError(f"a route of {length_m:.0f} m was requested but the longest this network allows "
                     f"(no edge used twice) is {best[0]:.0f} m")


def route_from_edges(net: RoadNetwork, edges) -> Route:
    """A stored route (edge ids in driving order) checked against ``net``: every edge on it and each followed
    by one it connects to; RouteError names the first that is not."""
    edges = [str(e) for e in edges]
    if not edges:
        raise RouteError("the stored route has no edges")
    succ = _successors(net)
    for k, e in enumerate(edges):
        if e not in net.edges:
            raise RouteError(f"the stored route's edge {e!r} is not in this network")
        if k and e not in succ.get(edges[k - 1], []):
            raise RouteError(f"the stored route's edge {e!r} does not follow {edges[k - 1]!r} in this network")
    return Route(tuple(edges), float(sum(net.edges[e].length_m for e in edges)))


@dataclass(frozen=True)
class EgoState:
    time_s: float
    xy: np.ndarray  # geometric centre [m]
    yaw_rad: float
    speed_mps: float
    edge: str
    distance_m: float  # driven since departure (SUMO's odometer)


class TrafficSim:
    """One libsumo simulation with an ego vehicle and background traffic.

    ``density`` is the number of background vehicles per km of lane kept on the network.
    """

    def __init__(self, net: RoadNetwork, route: Route, seed: int = 0, density: float = 6.0,
                 step_length_s: float = 0.1, ego_speed_mps: float | None = None) -> None:
        self.net = net
        self.route = route
        self.seed = seed
        self.density = density
        self.step_length_s = step_length_s
        self.ego_speed_mps = ego_speed_mps
        self._succ = _successors(net)
        lane_km = sum(len(e.lanes) * e.length_m for e in net.edges.values()) / 1000.0
        self.n_background = int(round(density * lane_km))
        self._n_added = 0
        self._closed = True
        self.start()

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        global _ACTIVE
        import libsumo

        if _ACTIVE is not None and _ACTIVE is not self:
            _ACTIVE.close()
        # --lanechange.duration: a lane change takes LANE_CHANGE_S and the vehicle moves sideways meanwhile;
        # SUMO's default is a jump of a lane width in one step, which no odometry can measure (on the
        # highway roundabout the ego jumped 2.4 and 4.0 m sideways at two junctions, and its filter had to
        # find it again).
        args = [sumo_binary("sumo"), "-n", str(self.net.net_file), "--step-length", str(self.step_length_s),
                "--seed", str(self.seed), "--time-to-teleport", "-1", "--no-step-log", "true",
                "--no-warnings", "true", "--collision.action", "warn", "--begin", "0",
                "--lanechange.duration", str(LANE_CHANGE_S)]
        try:
            if libsumo.isLoaded():
                libsumo.close()
            libsumo.start(args)
        except libsumo.TraCIException as exc:  # pragma: no cover - SUMO's own failures
            raise SimulationError(f"SUMO failed to start: {exc}") from None
        _ACTIVE = self
        self._closed = False
        self._n_added = 0
        self._rng = np.random.default_rng([self.seed, 31])  # background traffic: same seed, same traffic
        libsumo.route.add("ego_route", list(self.route.edges))
        libsumo.vehicle.add(EGO, "ego_route", typeID="DEFAULT_VEHTYPE", depart="0", departPos="5",
                            departSpeed="0", departLane="first")
        libsumo.vehicle.setColor(EGO, (255, 0, 0, 255))
        if self.ego_speed_mps is not None:
            libsumo.vehicle.setMaxSpeed(EGO, self.ego_speed_mps)
        self._top_up()
        libsumo.simulationStep()
        if EGO not in libsumo.vehicle.getIDList():
            raise SimulationError("SUMO could not insert the ego vehicle at the route's start")
        self._ego_len = libsumo.vehicle.getLength(EGO)

    def close(self) -> None:
        global _ACTIVE
        import libsumo

        if not self._closed:
            self._closed = True
            if _ACTIVE is self:
                _ACTIVE = None
                if libsumo.isLoaded():
                    libsumo.close()

    def __enter__(self) -> "TrafficSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check(self) -> None:
        if self._closed:
            raise SimulationError("this SUMO simulation was closed (libsumo runs one simulation per process)")

    # -- traffic -----------------------------------------------------------------------------
    def _top_up(self) -> None:
        import libsumo

        missing = self.n_background - (libsumo.vehicle.getIDCount() - (1 if self._ego_alive() else 0))
        starts = sorted(self.net.edges)
        for _ in range(max(0, min(missing, 50))):
            path = [starts[int(self._rng.integers(len(starts)))]]
            for _ in range(12):
                nxt = self._succ.get(path[-1], [])
                if not nxt:
                    break
                path.append(nxt[int(self._rng.integers(len(nxt)))])
            vid = f"bg{self._n_added}"
            self._n_added += 1
            libsumo.route.add(f"r_{vid}", path)
            libsumo.vehicle.add(vid, f"r_{vid}", typeID="DEFAULT_VEHTYPE", depart="now", departPos="random",
                                departSpeed="random", departLane="random")
            col = CAR_COLOURS[int(self._rng.integers(len(CAR_COLOURS)))]
            libsumo.vehicle.setColor(vid, (int(col[0]), int(col[1]), int(col[2]), 255))

    def _ego_alive(self) -> bool:
        import libsumo

        return EGO in libsumo.vehicle.getIDList()

    def step(self) -> bool:
        """Advance one step; False once the ego has reached the end of its route."""
        import libsumo

        self._check()
        try:
            libsumo.simulationStep()
            if int(round(libsumo.simulation.getTime() / self.step_length_s)) % 10 == 0:
                self._top_up()
        except libsumo.TraCIException as exc:
            raise SimulationError(f"SUMO failed at t={libsumo.simulation.getTime():.1f} s: {exc}") from None
        return self._ego_alive()

    @property
    def time_s(self) -> float:
        import libsumo

        return float(libsumo.simulation.getTime())

    def ego(self) -> EgoState:
        """The ego's state at its geometric centre."""
        import libsumo

        self._check()
        x, y = libsumo.vehicle.getPosition(EGO)
        yaw = float(frames.yaw_from_sumo_angle(libsumo.vehicle.getAngle(EGO)))
        xy = frames.centre_from_front_bumper((x, y), yaw, self._ego_len)
        edge = libsumo.vehicle.getRoadID(EGO)
        return EgoState(self.time_s, xy, yaw, float(libsumo.vehicle.getSpeed(EGO)), edge,
                        float(libsumo.vehicle.getDistance(EGO)))

    def move_ego(self, xy, yaw_rad: float, speed_mps: float | None = None) -> None:
        """Place the ego's centre at ``xy`` with ``yaw_rad`` (external driving; exact position)."""
        import libsumo

        self._check()
        libsumo.vehicle.setSpeedMode(EGO, 0)
        libsumo.vehicle.setLaneChangeMode(EGO, 0)
        fx, fy = frames.front_bumper_from_centre(xy, yaw_rad, self._ego_len)
        libsumo.vehicle.moveToXY(EGO, "", -1, float(fx), float(fy), float(frames.sumo_angle_from_yaw(yaw_rad)),
                                 keepRoute=2)
        if speed_mps is not None:
            libsumo.vehicle.setSpeed(EGO, float(speed_mps))

    def ego_stop_distance(self, horizon_m: float = 60.0) -> float | None:
        """Distance [m] within which the ego must stop, by SUMO's view of its lane: behind the leader
        (2 m gap kept) or at a red / yellow traffic light ahead; None when nothing is within ``horizon_m``."""
        import libsumo

        self._check()
        out = []
        leader = libsumo.vehicle.getLeader(EGO, horizon_m)
        if leader and leader[0]:
            out.append(leader[1] - 2.0)
        for _tls, _link, dist, state in libsumo.vehicle.getNextTLS(EGO):
            if dist <= horizon_m and state in "rRyY":
                out.append(dist - 1.0)
                break
        return min(out) if out else None

    def traffic_around(self, radius_m: float = 150.0) -> TrafficBoxes:
        """Other vehicles within ``radius_m`` of the ego as centre boxes for the ground renderer."""
        import libsumo

        self._check()
        ex, ey = libsumo.vehicle.getPosition(EGO)
        rows, cols = [], []
        for vid in libsumo.vehicle.getIDList():
            if vid == EGO:
                continue
            x, y = libsumo.vehicle.getPosition(vid)
            if (x - ex) ** 2 + (y - ey) ** 2 > radius_m ** 2:
                continue
            yaw = float(frames.yaw_from_sumo_angle(libsumo.vehicle.getAngle(vid)))
            length = libsumo.vehicle.getLength(vid)
            c = frames.centre_from_front_bumper((x, y), yaw, length)
            rows.append((c[0], c[1], yaw, length, libsumo.vehicle.getWidth(vid)))
            r, g, b, _a = libsumo.vehicle.getColor(vid)
            cols.append((r, g, b))
        return TrafficBoxes(np.array(rows, float).reshape(-1, 5), np.array(cols, np.float32).reshape(-1, 3))
