"""A task function whose module imports sim (and so numba) at the top, as benchmarks.drift does: a spawned
worker imports it before its set-up has set the thread counts."""

import sim  # noqa: F401


def compile_and_report(t: dict) -> dict:
    """Compile a parallel kernel afresh (no cache: numba's compiler runs and rereads its config), run it and a
    torch op, and report the thread counts and numba's threading layer as the worker's localizer would see them."""
    import numba
    import numpy as np
    import torch

    @numba.njit(parallel=True)
    def twice(x):
        out = np.empty_like(x)
        for i in numba.prange(x.shape[0]):
            out[i] = 2.0 * x[i]
        return out

    twice(np.arange(64.0))
    torch.ones(64, 64) @ torch.ones(64, 64)
    return {"layer": numba.threading_layer(), "numba_threads": numba.get_num_threads(),
            "torch_threads": torch.get_num_threads()}
