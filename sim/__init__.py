"""The simulated world and its sensors: road networks, world building, rendering, SUMO traffic.

``sim`` imports no torch. Submodules: :mod:`sim.spec` (world specs), :mod:`sim.network` (netgenerate,
OSM, highway-env -> SUMO networks), :mod:`sim.world` (the world builder), :mod:`sim.sensors`
(ground camera and satellite), :mod:`sim.traffic` (libsumo), :mod:`sim.trajectory` (record / replay).
"""
