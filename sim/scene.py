"""The process's kept world and cameras: one world and a few of its cameras, shared by whoever asks next.

A world is a pure function of its spec, a camera of its world and settings, and their users only read them
(rendering takes its randomness as an argument), so consecutive users of one world in a process (a drift
benchmark's routes in a worker, the regression benchmark's rows, an evaluation's localizers, training pairs,
the tests) share one build: the default scenario's world and cameras take 15 s and 600 MB, the small test
world's 5 s. One world is kept, with up to ``CAMERAS_KEPT`` ground and satellite cameras of it (the most
recently used); asking for another world releases the kept one and its cameras before the new one is built.
"""

from __future__ import annotations

import frames
from sim.sensors import GroundCamera, GroundConditions, SatelliteCamera, SatelliteCapture
from sim.spec import WorldSpec, parse_world_spec
from sim.world import World, build_world

CAMERAS_KEPT = 2  # of each kind, per kept world (eval and training ask for one capture time after another)
CAMERA_KINDS = ("default", "paper")  # the ground camera's intrinsics: frames.Intrinsics.kitti_like / .paper

_KEPT: dict = {"spec": None, "world": None, "ground": {}, "satellite": {}}


def intrinsics(camera: str) -> frames.Intrinsics:
    """The ground camera's intrinsics of a camera kind ("default" or "paper")."""
    if camera not in CAMERA_KINDS:
        raise ValueError(f"camera {camera!r}: one of {list(CAMERA_KINDS)}")
    return frames.Intrinsics.paper() if camera == "paper" else frames.Intrinsics.kitti_like()


def world(spec: str | WorldSpec) -> World:
    """The world of ``spec``, kept for the next call."""
    key = str(parse_world_spec(spec))
    if _KEPT["spec"] != key:
        release()
        _KEPT["world"], _KEPT["spec"] = build_world(key), key
    return _KEPT["world"]


def _camera(kind: str, key, make):
    cams = _KEPT[kind]
    if key in cams:
        cams[key] = cams.pop(key)  # the most recently used last
    else:
        while len(cams) >= CAMERAS_KEPT:
            cams.pop(next(iter(cams)))
        cams[key] = make()
    return cams[key]


def ground_camera(spec: str | WorldSpec, camera: str = "default",
                  conditions: GroundConditions = GroundConditions()) -> GroundCamera:
    """The ground camera of kind ``camera`` under ``conditions`` on the world of ``spec``, kept."""
    w, K = world(spec), intrinsics(camera)
    return _camera("ground", (camera, conditions), lambda: GroundCamera(w, K, conditions=conditions))


def satellite_camera(spec: str | WorldSpec, capture: SatelliteCapture = SatelliteCapture()) -> SatelliteCamera:
    """The satellite capture ``capture`` of the world of ``spec``, kept."""
    w = world(spec)
    return _camera("satellite", capture, lambda: SatelliteCamera(w, capture))


def scene(spec: str | WorldSpec, camera: str, ground: GroundConditions, satellite: SatelliteCapture) \
        -> tuple[World, GroundCamera, SatelliteCamera]:
    """(world, ground camera, satellite camera) of a scenario's settings, kept."""
    return world(spec), ground_camera(spec, camera, ground), satellite_camera(spec, satellite)


def cameras(w: World, camera: str, ground: GroundConditions, satellite: SatelliteCapture) \
        -> tuple[GroundCamera, SatelliteCamera]:
    """The cameras of a world given as an object (not kept: it need not be its spec's)."""
    return GroundCamera(w, intrinsics(camera), conditions=ground), SatelliteCamera(w, satellite)


def kept_spec() -> str | None:
    """The spec of the kept world (None: none)."""
    return _KEPT["spec"]


def release() -> None:
    """Drop the kept world and its cameras."""
    _KEPT.update(spec=None, world=None, ground={}, satellite={})
