"""The simulated world and its sensors: road networks, world building, rendering, SUMO traffic.

``sim`` imports no torch. Submodules: :mod:`sim.spec` (world specs), :mod:`sim.network` (netgenerate,
OSM, highway-env -> SUMO networks), :mod:`sim.world` (the world builder), :mod:`sim.sensors`
(ground camera and satellite), :mod:`sim.traffic` (libsumo), :mod:`sim.trajectory` (record / replay),
:mod:`sim.odometry` (drifting dead reckoning), :mod:`sim.loop` (the closed loop's core) and
:mod:`sim.env` (its gymnasium adapter, registered here as ``CrossViewLoop-v0``).
"""

import gymnasium as _gym

if "CrossViewLoop-v0" not in _gym.registry:
    _gym.register(id="CrossViewLoop-v0", entry_point="sim.env:CrossViewLoopEnv")
