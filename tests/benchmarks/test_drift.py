"""The drift benchmark's determinism and its outputs when it is stopped."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks.cli import main


def _args(scenario: str) -> list[str]:
    return ["drift", "--scenarios", scenario, "--odometry", "consumer", "--localizers", "classical", "--fusion",
            "filter", "--route-m", "80", "--seeds", "2", "--no-rrd", "--quiet"]


def _without_timing(path: Path) -> dict:
    doc = json.loads(path.read_text())
    doc.pop("timing", None)
    return doc


def test_the_same_command_gives_the_same_results_in_two_processes_and_with_one_or_two_workers(tmp_path, small_scenario):
    """summary.json of every episode, less its ``timing`` block (wall-clock), is byte-identical."""
    a, b = tmp_path / "a", tmp_path / "b"
    args = _args(small_scenario)
    assert main([*args, "--workers", "1", "--out", str(a)]) == 0
    subprocess.run([sys.executable, "-m", "benchmarks.cli", *args, "--workers", "2", "--out", str(b)], check=True,
                   capture_output=True, timeout=600)
    rows = [json.loads((d / "drift.json").read_text())["rows"] for d in (a, b)]
    for r in rows[0] + rows[1]:
        r.pop("timing")
    assert rows[0] == rows[1] and len(rows[0]) == 2
    summaries = sorted(p.relative_to(a) for p in a.rglob("summary.json"))
    assert len(summaries) == 2
    for rel in summaries:
        assert json.dumps(_without_timing(a / rel)) == json.dumps(_without_timing(b / rel))


@pytest.mark.slow  # a drift process stopped by a signal
def test_sigterm_on_a_drift_writes_what_was_done_and_a_rerun_completes_it(tmp_path, small_scenario):
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "benchmarks.cli", *_args(small_scenario)[:-4], "--seeds", "3", "--route-m", "200",
           "--no-rrd", "--quiet", "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600
    while not list(out.rglob("row.json")) and time.monotonic() < deadline:  # the first episode is done
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM and "stopped by SIGTERM" in err and "Traceback" not in err
    doc = json.loads((out / "drift.json").read_text())
    assert doc["complete"] is False and doc["stopped"] == "SIGTERM" and doc["tasks"] == 3
    assert 1 <= doc["done"] < 3 and all(r["complete"] for r in doc["rows"])
    assert "the same command again runs the rest" in (out / "table.md").read_text()
    # The same command again: what was done is read back, the rest runs.
    res = subprocess.run(cmd[:-1] + [str(out)], capture_output=True, text=True, timeout=600,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert res.returncode == 0, res.stderr
    done = json.loads((out / "drift.json").read_text())
    assert done["complete"] and done["done"] == 3 and done["rows"][: doc["done"]] == doc["rows"]
