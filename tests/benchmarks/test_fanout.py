"""The fan-out over worker processes and Ray: task order, failures, dead workers, stored results, interrupts."""

import os
import signal

import pytest

from benchmarks.fanout import Interrupted, TaskStore, death_reason, fan_out
from errors import CvloopError


def square(t: dict) -> dict:  # top level: worker processes import it
    if t.get("die"):
        os.kill(os.getpid(), signal.SIGKILL)
    if t.get("fail"):
        raise ValueError(f"no square for {t['x']}")
    if t.get("stop"):
        raise KeyboardInterrupt
    return {"x": t["x"] ** 2, "pid": os.getpid()}


def torch_threads(t: dict) -> dict:  # top level: worker processes import it
    import sys

    had = "torch" in sys.modules
    import torch

    return {"had_torch": had, "threads": torch.get_num_threads()}


def failed(t: dict, reason: str) -> dict:
    return {"x": None, "error": reason}


def test_fan_out_over_processes_keeps_the_task_order():
    tasks = [{"x": x} for x in range(6)]
    res = fan_out(square, tasks, workers=2, progress=False)
    assert [r["x"] for r in res] == [x * x for x in range(6)]
    # Ran in worker processes (how the tasks spread over the two workers is the scheduler's affair).
    assert all(r["pid"] != os.getpid() for r in res)


def test_a_worker_runs_one_thread_and_imports_torch_only_when_its_task_does():
    # A baseline localizer's worker is spared torch's import; a task that imports it gets one thread.
    assert fan_out(torch_threads, [{}, {}], workers=2, progress=False) == [{"had_torch": False, "threads": 1}] * 2


def test_a_worker_that_compiles_numba_kernels_keeps_one_thread_and_the_fork_safe_layer(monkeypatch):
    # The task's module imports sim (numba) before the worker sets its thread counts, as cvloop drift's does; a
    # compile then rereads numba's config from the environment. A shell without NUMBA_ variables, as a user's.
    from tests.benchmarks.numba_worker import compile_and_report

    for var in ("NUMBA_NUM_THREADS", "NUMBA_THREADING_LAYER", "OMP_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)
    want = {"layer": "workqueue", "numba_threads": 1, "torch_threads": 1}
    assert fan_out(compile_and_report, [{}, {}], workers=2, progress=False) == [want] * 2


def test_a_task_that_raises_is_a_failed_result_or_an_error_naming_it():
    tasks = [{"x": 1}, {"x": 2, "fail": True}, {"x": 3}]
    for workers in (1, 2):
        res = fan_out(square, tasks, workers=workers, progress=False, failed=failed)
        assert [r["x"] for r in res] == [1, None, 9]
        assert res[1]["error"] == "ValueError: no square for 2"
    with pytest.raises(CvloopError, match="'x': 2.*no square for 2"):
        fan_out(square, tasks, workers=2, progress=False)


def test_a_worker_killed_mid_task_fails_that_task_alone():
    tasks = [{"x": x, "die": x == 2} for x in range(6)]
    res = fan_out(square, tasks, workers=2, progress=False, failed=failed)
    assert [r["x"] for r in res] == [0, 1, None, 9, 16, 25]  # the others ran, in a replacement worker too
    assert res[2]["error"] == "worker process killed by SIGKILL"
    assert death_reason(3) == "worker process exited with code 3"


def test_finished_results_are_stored_and_read_back_for_the_same_request(tmp_path):
    store = TaskStore(lambda t: tmp_path / f"{t['x']}.json", lambda t: {"x": t["x"], "v": t.get("v", 1)},
                      keep=lambda r: r["x"] is not None)
    tasks = [{"x": 1}, {"x": 2, "fail": True}, {"x": 3}]
    res = fan_out(square, tasks, workers=1, progress=False, failed=failed, store=store)
    assert [r["x"] for r in res] == [1, None, 9]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["1.json", "3.json"]  # a failure is not kept
    # Read back: a task that would now fail is not run again; the failed one runs (and passes now).
    again = fan_out(square, [{"x": 1, "fail": True}, {"x": 2}, {"x": 3, "fail": True}], progress=False,
                    failed=failed, store=store)
    assert [r["x"] for r in again] == [1, 4, 9]
    # Another request (v = 2) is run again, not read back.
    assert fan_out(square, [{"x": 1, "v": 2, "fail": True}], progress=False, failed=failed, store=store)[0]["x"] is None
    (tmp_path / "3.json").write_text('{"request": {"x": 3, ')  # a damaged file: run again
    assert fan_out(square, [{"x": 3}], progress=False, store=store)[0]["x"] == 9


@pytest.mark.parametrize("workers", [1, 2])
def test_an_interrupt_stops_the_fan_out_with_the_results_done(workers):
    tasks = [{"x": 0}, {"x": 1}, {"x": 2, "stop": True}] if workers == 1 else [{"x": 0}, {"x": 1}]
    if workers == 1:
        with pytest.raises(Interrupted) as exc:
            fan_out(square, tasks, workers=1, progress=False, failed=failed)
        assert [r and r["x"] for r in exc.value.results] == [0, 1, None]
        assert isinstance(exc.value.cause, KeyboardInterrupt)
    else:
        # In the parent (the workers ignore SIGINT): a signal while it waits stops the workers.
        def alarm(*_):
            raise KeyboardInterrupt

        old = signal.signal(signal.SIGALRM, alarm)
        signal.setitimer(signal.ITIMER_REAL, 0.5)
        try:
            with pytest.raises(Interrupted) as exc:
                fan_out(sleepy, [{"s": 30}, {"s": 30}], workers=2, progress=False)
        finally:
            signal.signal(signal.SIGALRM, old)
        assert exc.value.results == [None, None]


def sleepy(t: dict) -> dict:
    import time

    time.sleep(t["s"])
    return t


@pytest.mark.slow  # Ray, an optional back end
def test_fan_out_on_a_local_ray_instance():
    pytest.importorskip("ray")
    tasks = [{"x": x} for x in range(4)] + [{"x": 4, "fail": True}, {"x": 5, "die": True}]
    res = fan_out(square, tasks, ray_address="local", progress=False, failed=failed)
    assert [r["x"] for r in res] == [0, 1, 4, 9, None, None]
    assert "no square for 4" in res[4]["error"]
    assert res[5]["error"].startswith("on Ray: ") and "Crashed" in res[5]["error"]  # its worker died
    assert all(r["pid"] != os.getpid() for r in res[:4])  # ran in Ray's worker processes


def test_workers_die_with_their_parent(tmp_path):
    """A parent killed by SIGKILL cannot stop its workers; the kernel does (no orphan runs on for nobody)."""
    import subprocess
    import sys
    import time

    pids = tmp_path / "pids"
    code = ("import sys; sys.path.insert(0, '.')\n"
            "from benchmarks.fanout import fan_out\n"
            "from tests.benchmarks.test_fanout import sleepy_pid\n"
            f"fan_out(sleepy_pid, [{{'s': 60, 'log': {str(pids)!r}}}] * 2, workers=2, progress=False)\n")
    parent = subprocess.Popen([sys.executable, "-c", code])
    deadline = time.monotonic() + 120
    while (not pids.exists() or len(pids.read_text().split()) < 2) and time.monotonic() < deadline:
        time.sleep(0.2)
    workers = [int(p) for p in pids.read_text().split()]
    parent.kill()
    parent.wait()
    time.sleep(1.0)
    for pid in workers:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        state = open(f"/proc/{pid}/stat").read().split()[2] if os.path.exists(f"/proc/{pid}/stat") else "X"
        assert state == "Z", f"worker {pid} outlived its parent"


def sleepy_pid(t: dict) -> dict:
    import time

    with open(t["log"], "a") as fh:
        fh.write(f"{os.getpid()}\n")
    time.sleep(t["s"])
    return t
