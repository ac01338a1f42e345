"""The simulated world and its sensors: road networks, world building, rendering, SUMO traffic.

``sim`` imports no torch. Submodules: :mod:`sim.spec` (world specs), :mod:`sim.network` (netgenerate,
OSM, highway-env -> SUMO networks), :mod:`sim.world` (the world builder), :mod:`sim.sensors`
(ground camera and satellite), :mod:`sim.traffic` (libsumo), :mod:`sim.trajectory` (record / replay),
:mod:`sim.odometry` (drifting dead reckoning), :mod:`sim.loop` (the closed loop's core) and
:mod:`sim.env` (its gymnasium adapter, registered here as ``CrossViewLoop-v0``).
"""

import os as _os

import gymnasium as _gym
import numba as _numba

# numba's fork-safe threading layer (unless the user chose one): gymnasium's async vector env and
# process pools fork after the parent has rendered, and GNU OpenMP aborts on such a fork.
if "NUMBA_THREADING_LAYER" not in _os.environ:
    _numba.config.THREADING_LAYER = "workqueue"

if "CrossViewLoop-v0" not in _gym.registry:
    _gym.register(id="CrossViewLoop-v0", entry_point="sim.env:CrossViewLoopEnv")
