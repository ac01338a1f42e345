"""Fan independent benchmark tasks out over worker processes, or over a Ray cluster.

libsumo runs one simulation per process and numba / torch threads do not mix well with more
processes than cores, so each task runs in a worker process with one thread (``spawn``: no state is
inherited). The parent hands each worker one task at a time over a pipe of its own, so it always knows
which task a worker holds: a worker that dies (killed, out of memory, a crash in native code) fails that
task alone, with the signal or exit code as its reason, and a fresh worker takes the remaining tasks.
``ray_address`` sends the same tasks to a Ray cluster instead (``"local"`` starts a local Ray instance;
Ray is the optional extra ``pip install -e '.[ray]'``, and a cluster's nodes need this package installed).

Results come back in the order of the tasks, whatever the order of completion. A task that raises or
whose worker dies becomes ``failed(task, reason)`` when the caller gives ``failed``; without it the
fan-out raises :class:`errors.CvloopError` naming the task. With a :class:`TaskStore`, each finished
result is written to disk as it arrives and a rerun of the same request reads it back instead of running
the task again. An interrupt (SIGINT, or SIGTERM / SIGHUP through :class:`errors.Stopped`) stops the
workers and raises :class:`Interrupted`, which carries the results that were done.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import sys
from collections import deque
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable

from tqdm import tqdm

from errors import CvloopError


class Interrupted(KeyboardInterrupt):
    """A fan-out stopped by an interrupt: ``results`` [one per task, None where not done] and the
    interrupt itself (``cause``, a KeyboardInterrupt or :class:`errors.Stopped`) to re-raise."""

    def __init__(self, results: list, cause: KeyboardInterrupt) -> None:
        super().__init__(str(cause))
        self.results, self.cause = results, cause


class TaskStore:
    """Finished tasks' results on disk: ``path(task)`` is a JSON file {"request": request(task), "result":
    ...}. A stored result is reused only when its request equals the task's (so a changed option, seed or
    checkpoint hash runs again) and ``keep(result)`` holds (failed results are not kept)."""

    def __init__(self, path: Callable[[dict], Path], request: Callable[[dict], dict],
                 keep: Callable[[object], bool] = lambda r: True) -> None:
        self.path, self.request, self.keep = path, request, keep

    def load(self, task: dict):
        """The stored result of ``task``, or None."""
        p = self.path(task)
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("request") != json.loads(json.dumps(self.request(task))):
            return None
        return doc.get("result")

    def save(self, task: dict, result) -> None:
        if not self.keep(result):
            return
        from benchmarks.provenance import write_json

        p = self.path(task)
        p.parent.mkdir(parents=True, exist_ok=True)
        write_json(p, {"request": self.request(task), "result": result}, indent=1)


def _init_worker(threads: int) -> None:
    # The parent decides what an interrupt does (it stops the workers); a terminal's Ctrl-C reaches the
    # whole process group, and a worker that took it would die mid-task and look like a crash.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The parent stops a worker with SIGTERM: exit through Python, so that the worker's finalizers run (its
    # semaphores are released, not reported leaked by the resource tracker).
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    _die_with_parent()
    # Read by numba and by torch when they are imported (a worker of a baseline localizer never imports torch).
    os.environ["NUMBA_NUM_THREADS"] = str(threads)
    os.environ["OMP_NUM_THREADS"] = str(threads)
    if "torch" in sys.modules:  # imported before the environment was set (by the module of the task function)
        sys.modules["torch"].set_num_threads(threads)
    if "numba" in sys.modules:  # likewise (sim imports it)
        import numba
        from numba.core import config

        # Its config read again now (its compiler would at its first compile, and fail once the pool is up);
        # the pool's size was fixed at its import, the threads a kernel uses are set here.
        config.reload_config()
        numba.set_num_threads(min(threads, config.NUMBA_NUM_THREADS))
    from benchmarks.machine import pin_allocator

    pin_allocator()


def _die_with_parent() -> None:
    """On Linux, have the kernel kill this worker when its parent dies (a SIGKILL leaves the parent no time
    to stop its workers, which would otherwise run their task to the end for nobody)."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def _serve(fn: Callable[[dict], object], threads: int, conn) -> None:
    """A worker: run each task the parent sends until it sends None."""
    _init_worker(threads)
    while True:
        task = conn.recv()
        if task is None:
            return
        try:
            out = ("done", fn(task))
        except Exception as exc:  # the task's own error, sent back as its reason
            out = ("error", f"{type(exc).__name__}: {exc}")
        conn.send(out)


def death_reason(exitcode: int | None) -> str:
    """A dead worker's exit code as words: 'killed by SIGKILL', 'exited with code 3'."""
    if exitcode is not None and exitcode < 0:
        try:
            return f"worker process killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"worker process killed by signal {-exitcode}"
    return f"worker process exited with code {exitcode}"


def fan_out(fn: Callable[[dict], object], tasks: list[dict], workers: int = 1, ray_address: str | None = None,
            progress: bool = True, desc: str = "tasks", failed: Callable[[dict, str], object] | None = None,
            store: TaskStore | None = None) -> list:
    """``[fn(t) for t in tasks]``, in worker processes (``workers`` > 1) or on Ray (``ray_address``); see
    the module doc for ``failed`` and ``store``."""
    results: list = [None] * len(tasks)
    pending = []
    for i, t in enumerate(tasks):
        got = store.load(t) if store is not None else None
        if got is not None:
            results[i] = got
        else:
            pending.append(i)
    if store is not None and len(pending) < len(tasks) and progress:
        print(f"{desc}: {len(tasks) - len(pending)} of {len(tasks)} tasks read back from an earlier run")

    def finish(i: int, kind: str, value) -> None:
        if kind == "done":
            results[i] = value
            if store is not None:
                store.save(tasks[i], value)
        elif failed is not None:
            results[i] = failed(tasks[i], value)
        else:
            raise CvloopError(f"task {tasks[i]} failed: {value}")

    bar = tqdm(total=len(pending), disable=not progress, desc=desc + (" (ray)" if ray_address else ""))
    try:
        if ray_address:
            _ray(fn, tasks, pending, ray_address, finish, bar)
        elif workers <= 1 or len(pending) <= 1:
            for i in pending:
                if failed is None:  # the task's own error, as it is
                    value = ("done", fn(tasks[i]))
                else:
                    try:
                        value = ("done", fn(tasks[i]))
                    except Exception as exc:
                        value = ("error", f"{type(exc).__name__}: {exc}")
                finish(i, *value)
                bar.update()
        else:
            _processes(fn, tasks, pending, workers, finish, bar)
    except KeyboardInterrupt as exc:
        raise Interrupted(results, exc) from None
    finally:
        bar.close()
    return results


def _processes(fn, tasks, pending: list[int], workers: int, finish, bar) -> None:
    ctx = mp.get_context("spawn")
    queue = deque(pending)
    busy: dict = {}  # connection -> (process, task index)

    def start_worker() -> None:
        here, there = ctx.Pipe()
        proc = ctx.Process(target=_serve, args=(fn, 1, there), daemon=True)
        proc.start()
        there.close()
        give(here, proc)

    def give(conn, proc) -> None:
        if not queue:
            conn.send(None)
            conn.close()
            proc.join()
            return
        i = queue.popleft()
        conn.send(tasks[i])
        busy[conn] = (proc, i)

    try:
        for _ in range(min(workers, len(queue))):
            start_worker()
        while busy:
            ready = set(wait(list(busy) + [p.sentinel for p, _ in busy.values()]))
            for conn, (proc, i) in list(busy.items()):
                if conn in ready:
                    try:
                        kind, value = conn.recv()
                    except (EOFError, OSError):  # it died while sending
                        proc.join()
                        kind, value = "error", death_reason(proc.exitcode)
                    del busy[conn]
                    finish(i, kind, value)
                    bar.update()
                    if proc.is_alive():
                        give(conn, proc)
                    elif queue:
                        start_worker()
                elif proc.sentinel in ready:
                    proc.join()
                    del busy[conn]
                    conn.close()
                    finish(i, "error", death_reason(proc.exitcode))
                    bar.update()
                    if queue:
                        start_worker()
    finally:
        for proc, _ in busy.values():
            proc.terminate()
        for proc, _ in busy.values():
            proc.join(timeout=10)


def _ray(fn, tasks, pending: list[int], address: str, finish, bar) -> None:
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
    refs = []
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = [remote.remote(tasks[i]) for i in pending]
        for i, ref in zip(pending, refs):
            try:
                value = ("done", ray.get(ref))
            except Exception as exc:  # the task's error (Ray's wrapper holds it as .cause) or its worker's death
                cause = getattr(exc, "cause", None) or exc
                text = str(cause).strip().splitlines()
                value = ("error", f"on Ray: {type(cause).__name__}: {text[0] if text else ''}")
            finish(i, *value)
            bar.update()
    except KeyboardInterrupt:
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
