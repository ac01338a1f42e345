"""The simulated world and its sensors: road networks, world building, rendering, SUMO traffic.

``sim`` imports no torch. Submodules: :mod:`sim.spec` (world specs), :mod:`sim.network` (netgenerate,
OSM, highway-env -> SUMO networks), :mod:`sim.world` (the world builder), :mod:`sim.sensors`
(ground camera and satellite), :mod:`sim.traffic` (libsumo), :mod:`sim.trajectory` (record / replay),
:mod:`sim.odometry` (drifting dead reckoning), :mod:`sim.loop` (the closed loop's core) and
:mod:`sim.env` (its gymnasium adapter, registered here as ``CrossViewLoop-v0``).
"""

import os as _os

# numba's fork-safe threading layer (unless the user chose one): gymnasium's async vector env and
# process pools fork after the parent has rendered, and GNU OpenMP aborts on such a fork. It is chosen in
# the environment, not in numba.config alone: numba's compiler reads its whole config from the environment
# again whenever a NUMBA_ variable changed (a benchmark worker sets NUMBA_NUM_THREADS), which would put the
# default layer back, GNU OpenMP, whose runtime is torch's own and whose thread count it then sets for torch.
_os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

import gymnasium as _gym  # noqa: E402
import numba as _numba  # noqa: E402

_numba.config.THREADING_LAYER = _os.environ["NUMBA_THREADING_LAYER"]  # where numba was imported before sim

if "CrossViewLoop-v0" not in _gym.registry:
    _gym.register(id="CrossViewLoop-v0", entry_point="sim.env:CrossViewLoopEnv")
