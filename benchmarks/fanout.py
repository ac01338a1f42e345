"""Fan independent benchmark tasks out over worker processes, or over a Ray cluster.

libsumo runs one simulation per process and numba / torch threads do not mix well with more
processes than cores, so each task runs in its own worker process with one thread each (``spawn``:
no state is inherited). ``ray_address`` sends the same tasks to a Ray cluster instead (``"local"``
starts a local Ray instance; Ray is the optional extra ``pip install -e '.[ray]'``, and a cluster's
nodes need this package installed). Results come
back in the order of the tasks, whatever the order of completion; a failing task raises in the caller
with the task named.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from typing import Callable

from tqdm import tqdm

from errors import CvloopError


def _init_worker(threads: int) -> None:
    os.environ["NUMBA_NUM_THREADS"] = str(threads)
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import torch

    from benchmarks.machine import pin_allocator

    torch.set_num_threads(threads)
    pin_allocator()


def fan_out(fn: Callable[[dict], dict], tasks: list[dict], workers: int = 1, ray_address: str | None = None,
            progress: bool = True, desc: str = "tasks") -> list[dict]:
    """``[fn(t) for t in tasks]``, in worker processes (``workers`` > 1) or on Ray (``ray_address``)."""
    if ray_address:
        return _ray(fn, tasks, ray_address, progress, desc)
    if workers <= 1 or len(tasks) <= 1:
        return [fn(t) for t in tqdm(tasks, disable=not progress, desc=desc)]
    results: list = [None] * len(tasks)
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx, initializer=_init_worker,
                                initargs=(1,)) as pool:
        futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        for fut in tqdm(cf.as_completed(futures), total=len(futures), disable=not progress, desc=desc):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except Exception as exc:  # a worker's error, named by its task
                raise CvloopError(f"task {tasks[i]} failed: {exc}") from None
    return results


def _ray(fn, tasks, address: str, progress: bool, desc: str) -> list[dict]:
    try:
        import ray
    except ImportError:
        raise CvloopError("--ray needs the optional extra: pip install -e '.[ray]'") from None
    started = False
    if not ray.is_initialized():
        # The cluster's workers import this package as installed there (same interpreter for "local").
        ray.init(address=None if address == "local" else address, include_dashboard=False, log_to_driver=False,
                 **({"num_cpus": os.cpu_count()} if address == "local" else {}))
        started = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        refs = [remote.remote(t) for t in tasks]
        out = []
        for i, ref in enumerate(tqdm(refs, disable=not progress, desc=f"{desc} (ray)")):
            try:
                out.append(ray.get(ref))
            except Exception as exc:
                raise CvloopError(f"task {tasks[i]} failed on Ray: {exc}") from None
        return out
    finally:
        if started:
            ray.shutdown()
